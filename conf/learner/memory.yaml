# Alg. 2, memory-based (local CECER): a local dual and a local linear Gaussian per query, in ask.
# Every hyperparameter, its default and its meaning: npss.learners.memory (the Config dataclass).
# Override any of them on the command line, e.g. learner.epsilon=1.0
defaults:
  - /schema/learner/memory@_here_
  - _self_
