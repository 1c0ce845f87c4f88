# Gymnasium CartPole-v1 physics; context (cart mass, pole half-length); linear bang-bang policy.
# Every option, its default and its meaning: npss.tasks.cartpole (the Config dataclass).
defaults:
  - /schema/task/cartpole@_here_
  - _self_
