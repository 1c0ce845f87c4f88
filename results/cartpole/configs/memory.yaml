task: cartpole
learner: memory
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
  gamma_per_dim: 0.04
  gamma_per_dim_final: 0.0
  gamma_decay_iterations: 500
  local_features: squares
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
  epsilon: 0.5
  epsilon_final: 0.0
  epsilon_decay_iterations: 500
  eta0: 1.0
  dual_seed_stride: 8
  eta_min: 1.0e-06
  eta_max: 1000000.0
  newton_tol: 1.0e-07
  newton_max_iter: 50
  fraction_to_boundary: 0.99
  eta_max_shrink: 5.0
  armijo: 0.0001
  max_backtracks: 30
  return_transform: none
  dual_threads: 1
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
