# npss-run: one experiment = one learner x one task x one schedule, several seeded trials.
# Schema and documentation of every key: npss.config.RunSchema / npss.config.RunConfig.
# Choosing a task selects its paper schedule (schedule=paper_<task>) unless schedule= is given.
defaults:
  - npss_schema
  - learner: hybrid
  - task: cartpole
  - schedule: paper_${task}
  # the learner's defaults for this task, if it has any (Learner.task_defaults, e.g. hybrid_hole)
  - optional learner_task: ${learner}_${task}
  - _self_

trials: 5
trial_ids: null
seed: 0
jobs: 1
log_episodes: true
checkpoint_every: 10
on_bad_return: stop
progress: true
resume: null
objective: final_eval_return

hydra:
  run:
    dir: ${oc.env:NPSS_RESULTS,results}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}_${task.name}_${learner.name}
  sweep:
    dir: ${oc.env:NPSS_RESULTS,results}/sweeps/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}
    subdir: ${hydra.job.num}_${task.name}_${learner.name}
  job:
    chdir: false
  hydra_logging:  # Optuna's storage layer (alembic) announces its plugins at INFO: 7 lines
    loggers:
      alembic:
        level: WARNING
  help:
    app_name: npss-run
    header: |
      npss-run: one experiment = one learner x one task x one schedule, several seeded trials
      (contextual policy search with eager, memory-based and hybrid non-parametric search).
    footer: |
      Every learner/task key, its default and its meaning: the Config dataclasses of
      npss.learners.<name> and npss.tasks.<module>; the design: docs/ in the repository.
      Hydra's own options: npss-run --hydra-help.
    template: |
      ${hydra.help.header}
      Usage: npss-run [KEY=VALUE ...]          one run, logs in results/runs/<date>/<time>_<task>_<learner>/
             npss-run -m KEY=A,B ... [...]    a sweep (multirun), one folder per job
             npss-run resume=<run folder>     continue an interrupted run

      Config groups (choose one option each; choosing a task selects schedule=paper_<task>):
      $APP_CONFIG_GROUPS
      (schema/learner and schema/task are the validation schemas behind the groups, not choices;
      learner_task holds a learner's defaults for one task and is chosen with the pair.)
      Top-level keys: trials (5), trial_ids (null | [t, ...]), seed (0), jobs (1),
      resume (null | <folder> | auto), log_episodes (true), checkpoint_every (10),
      on_bad_return (stop | drop), progress (true), objective (final_eval_return | ...).
      Set any learner or task option with its group prefix, e.g. learner.epsilon=1.0.

      Examples:
        npss-run learner=hybrid task=hole                  the paper's hole-reaching experiment
        npss-run learner=memory task=cartpole trials=3 seed=7
        npss-run learner=eager task=hole schedule=smoke    a tiny schedule, seconds
        npss-run -m learner=eager,memory,hybrid task=cartpole
        npss-run --cfg job learner=memory                  print the composed configuration

      The default configuration:
      -------
      $CONFIG
      -------
      ${hydra.help.footer}
