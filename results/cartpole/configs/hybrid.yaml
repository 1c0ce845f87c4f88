task: cartpole
learner: hybrid
task_options:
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
learner_options:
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
schedule:
  initial: 300
  per_iteration: 60
  keep: 300
  iterations: 100
  eval_contexts: 100
  eval_every: 1
trials: 5
trial_ids:
- 0
seed: 0
jobs: 1
log_episodes: true
checkpoint_every: 10
on_bad_return: stop
progress: true
