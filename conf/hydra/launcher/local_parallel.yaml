# Local parallel jobs in worker processes (joblib/loky), e.g.
#   npss-run -m hydra/launcher=local_parallel hydra.launcher.n_jobs=2 learner=eager,memory,hybrid
# Needs the joblib extra: pip install -e ".[joblib]".
defaults:
  - joblib
n_jobs: 2
