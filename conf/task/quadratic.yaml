# Synthetic R = -||theta - f(c)||^2 with a smooth non-linear optimum f (tests, demos).
# Every option, its default and its meaning: npss.tasks.quadratic (the Config dataclass).
defaults:
  - /schema/task/quadratic@_here_
  - _self_
