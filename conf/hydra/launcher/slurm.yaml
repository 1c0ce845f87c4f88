# Slurm through submitit: one Slurm job per sweep job (a job array), e.g.
#   npss-run -m hydra/launcher=slurm hydra.launcher.partition=cpu hydra.launcher.timeout_min=600 \
#       learner=eager,memory,hybrid,creps task=hole
# cpus_per_task CPUs each; set jobs= to the same number to run a job's trials in parallel.
# Needs the slurm extra: pip install -e ".[slurm]".
defaults:
  - submitit_slurm
partition: null
timeout_min: 240
cpus_per_task: 2
mem_gb: 8
tasks_per_node: 1
