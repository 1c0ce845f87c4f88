# npss-run: one experiment = one learner x one task x one schedule, several seeded trials.
# Schema and documentation of every key: npss.config.RunSchema / npss.config.RunConfig.
# Choosing a task selects its paper schedule (schedule=paper_<task>) unless schedule= is given.
defaults:
  - npss_schema
  - learner: hybrid
  - task: cartpole
  - schedule: paper_${task}
  - _self_

trials: 5
seed: 0
jobs: 1
log_episodes: true
checkpoint_every: 1
on_bad_return: stop
progress: true
resume: null

hydra:
  run:
    dir: ${oc.env:NPSS_RESULTS,results}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}_${task.name}_${learner.name}
  sweep:
    dir: ${oc.env:NPSS_RESULTS,results}/sweeps/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}_${task.name}_${learner.name}
  job:
    chdir: false
