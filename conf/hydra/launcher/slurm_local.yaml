# submitit's local executor: the Slurm code path (pickled jobs, .submitit/ logs) on this machine,
# for trying a Slurm sweep before submitting it, e.g.
#   npss-run -m hydra/launcher=slurm_local learner=eager,memory schedule=smoke
# Needs the slurm extra: pip install -e ".[slurm]".
defaults:
  - submitit_local
timeout_min: 60
cpus_per_task: 1
