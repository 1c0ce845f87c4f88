# @package hydra.sweeper
# Optuna's TPE sampler with a fixed seed over the main knobs of the locally weighted learners
# (memory, hybrid): the KL bound, the entropy reduction per update and the locality bandwidth.
# Needs the optional extra: pip install -e ".[optuna]". The objective is the job's return value,
# chosen with objective=... (default final_eval_return, maximised; see npss.experiment.objective).
#   npss-run -m hydra/sweeper=tpe hydra.sweeper.n_trials=6 learner=hybrid task=cartpole schedule=smoke
# For objective=final_eval_distance add hydra.sweeper.direction=minimize.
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
  learner.epsilon: interval(0.25, 2.0)
  learner.gamma_per_dim: tag(log, interval(0.005, 0.1))
  learner.bandwidth: interval(0.08, 0.3)
