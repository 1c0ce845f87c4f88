# Planar 5-link hole reaching with a 30-parameter DMP; context (width, centre x, depth).
# Every option, its default and its meaning: npss.tasks.hole_reaching (the Config dataclass).
defaults:
  - /schema/task/hole@_here_
  - _self_
