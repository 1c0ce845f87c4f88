# Alg. 1, eager: global NP-REPS weighting and a weighted GP policy, both in tell.
# Every hyperparameter, its default and its meaning: npss.learners.eager (the Config dataclass).
# Override any of them on the command line, e.g. learner.epsilon=1.0
defaults:
  - /schema/learner/eager@_here_
  - _self_
