# Planar 5-link hole reaching, the original task of the paper's ref. [15] (HR-T): PD-tracked DMP
# on a double integrator, per-step collision cost, context (width, centre x, depth).
# Every option, its default and its meaning: npss.tasks.hole_toolbox (the Config dataclass).
defaults:
  - /schema/task/hole_toolbox@_here_
  - _self_
