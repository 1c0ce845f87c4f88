hydra:
  run:
    dir: ${oc.env:NPSS_RESULTS,results}/runs/${now:%Y-%m-%d}/${now:%H-%M-%S-%f}_${task.name}_${learner.name}
  sweep:
    dir: results/sweeps/paper_cartpole
    subdir: ${hydra.job.num}_${task.name}_${learner.name}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: -1
    backend: null
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params: null
  help:
    app_name: npss-run
    header: 'npss-run: one experiment = one learner x one task x one schedule, several
      seeded trials

      (contextual policy search with eager, memory-based and hybrid non-parametric
      search).

      '
    footer: 'Every learner/task key, its default and its meaning: the Config dataclasses
      of

      npss.learners.<name> and npss.tasks.<module>; the design: docs/ in the repository.

      Hydra''s own options: npss-run --hydra-help.

      '
    template: "${hydra.help.header}\nUsage: npss-run [KEY=VALUE ...]          one\
      \ run, logs in results/runs/<date>/<time>_<task>_<learner>/\n       npss-run\
      \ -m KEY=A,B ... [...]    a sweep (multirun), one folder per job\n       npss-run\
      \ resume=<run folder>     continue an interrupted run\n\nConfig groups (choose\
      \ one option each; choosing a task selects schedule=paper_<task>):\n$APP_CONFIG_GROUPS\n\
      (schema/learner and schema/task are the validation schemas behind the groups,\
      \ not choices;\nlearner_task holds a learner's defaults for one task and is\
      \ chosen with the pair.)\nTop-level keys: trials (5), trial_ids (null | [t,\
      \ ...]), seed (0), jobs (1),\nresume (null | <folder> | auto), log_episodes\
      \ (true), checkpoint_every (10),\non_bad_return (stop | drop), progress (true),\
      \ objective (final_eval_return | ...).\nSet any learner or task option with\
      \ its group prefix, e.g. learner.epsilon=1.0.\n\nExamples:\n  npss-run learner=hybrid\
      \ task=hole                  the paper's hole-reaching experiment\n  npss-run\
      \ learner=memory task=cartpole trials=3 seed=7\n  npss-run learner=eager task=hole\
      \ schedule=smoke    a tiny schedule, seconds\n  npss-run -m learner=eager,memory,hybrid\
      \ task=cartpole\n  npss-run --cfg job learner=memory                  print\
      \ the composed configuration\n\nThe default configuration:\n-------\n$CONFIG\n\
      -------\n${hydra.help.footer}\n"
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
      alembic:
        level: WARNING
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks: {}
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra/launcher=joblib
    - hydra.sweep.dir=results/sweeps/paper_cartpole
    - hydra.mode=MULTIRUN
    task:
    - learner=memory,hybrid,eager,creps
    - task=cartpole
    - trial_ids=[0],[1],[2],[3],[4]
  job:
    name: run
    chdir: false
    override_dirname: learner=memory,hybrid,eager,creps,task=cartpole,trial_ids=[0],[1],[2],[3],[4]
    id: ???
    num: ???
    config_name: config
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: .  # the project root (absolute path left out)
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: npss.conf
      schema: pkg
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      task: cartpole
      learner: hybrid
      learner_task: hybrid_cartpole
      schedule: paper_cartpole
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib
      hydra/output: default
  verbose: false
learner:
  name: hybrid
  epsilon: 0.5
  epsilon_final: 0.0
  epsilon_decay_iterations: 500
  features: nystrom
  nystrom_size: 500
  nystrom_jitter: 1.0e-08
  nystrom_eigen_cut: 1.0e-10
  nystrom_pivot_tol: 1.0e-06
  v_lengthscale: 1.0
  v_penalty: 0.001
  v_lengthscale_grid:
  - 0.5
  - 1.0
  - 2.0
  v_penalty_grid:
  - 0.01
  - 0.001
  - 0.0001
  cv_every: 25
  cv_folds: 5
  cv_subsample: 1000
  cv_nystrom_size: 200
  cv_gtol: 0.0001
  cv_maxiter: 50
  cv_race_margin: 0.05
  cv_race_folds: 2
  feature_penalty: 0.0
  eta_start: 1.0
  eta_bounds:
  - 1.0e-06
  - 1000000.0
  dual_maxiter: 200
  dual_gtol: 1.0e-06
  dual_ftol: 1.0e-12
  kl_tolerance: 0.1
  ess_factor: 10.0
  return_transform: none
  dual_threads: 1
  gamma_per_dim: 0.04
  gamma_per_dim_final: 0.0
  gamma_decay_iterations: 500
  local_features: linear
  ridge_scale: 0.0001
  query_chunk: 300
  query_threads: 0
  jitter_scale: 1.0e-10
  psd_tolerance: 1.0e-10
  cecer_bisection_steps: 50
  entropy_reference: memory
  entropy_target: covariance
  entropy_rule: bound
  entropy_uniform_share: 0.0
  cecer_max_expansion: 0.0
  moment_weight_floor: 1.0e-30
  covariance_source: residuals
  steps_share: 0.0
  mean_correction_width: 0.0
  fit_threads: 1
  bandwidth: 0.15
  adapt_bandwidth: true
  bandwidth_growth: 1.2
  bandwidth_max_widenings: 5
  bandwidth_max: 0.5
  min_ess_q_per_dim: 4.0
  bandwidth_scales: null
task:
  name: cartpole
  context_low:
  - 0.8
  - 0.4
  context_high:
  - 1.2
  - 0.6
  gravity: 9.8
  masspole: 0.1
  force_mag: 10.0
  tau: 0.02
  x_threshold: 2.4
  theta_threshold: 0.20943951023931953
  max_steps: 500
  init: uniform
  init_range: 0.05
  init_mean:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  init_std:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
schedule:
  initial: 300
  per_iteration: 60
  keep: 300
  iterations: 100
  eval_contexts: 100
  eval_every: 1
resume: null
objective: final_eval_return
trials: 5
trial_ids: null
seed: 0
jobs: 1
log_episodes: true
checkpoint_every: 10
on_bad_return: stop
progress: true
