# Baseline: contextual REPS with quadratic context features and a linear-Gaussian policy.
# Every hyperparameter, its default and its meaning: npss.learners.creps (the Config dataclass).
# Override any of them on the command line, e.g. learner.epsilon=1.0
defaults:
  - /schema/learner/creps@_here_
  - _self_
