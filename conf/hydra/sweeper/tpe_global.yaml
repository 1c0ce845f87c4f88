# @package hydra.sweeper
# Optuna's TPE sampler with a fixed seed for the learners with one global dual (eager, creps):
# the KL bound.
# Needs the optional extra: pip install -e ".[optuna]".
#   npss-run -m hydra/sweeper=tpe_global hydra.sweeper.n_trials=6 learner=creps task=cartpole schedule=smoke
defaults:
  - optuna
  - _self_

direction: maximize
study_name: npss
storage: null
n_trials: 20
n_jobs: 1
sampler:
  seed: 0
params:
  learner.epsilon: interval(0.1, 2.0)
