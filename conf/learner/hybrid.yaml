# Alg. 3, hybrid: the global NP-REPS weighting in tell, the local linear Gaussian fit per query in ask.
# Every hyperparameter, its default and its meaning: npss.learners.hybrid (the Config dataclass).
# Override any of them on the command line, e.g. learner.epsilon=1.0
defaults:
  - /schema/learner/hybrid@_here_
  - _self_
