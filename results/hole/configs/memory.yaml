task: hole
learner: memory
task_options:
  context_low:
  - 0.1
  - 0.5
  - 0.5
  context_high:
  - 0.4
  - 2.5
  - 1.5
  start_q:
  - 1.5707963267948966
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  link_lengths:
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  - 1.0
  collision_penalty: 100.0
  acc_cost: 5.0e-08
  weights_scale: 500.0
  goal_scale: 1.0
  alpha_phase: 2.5
  alpha_z: 25.0
  tau: 2.0
  dt: 0.01
  steps: 200
  num_basis: 5
  bandwidth_factor: 3.0
  max_vel: 6.283185307179586
  points_per_link: 100
  success_distance: 0.005
  init_goals:
  - 2.0
  - -0.7
  - -0.7
  - -1.1
  - -1.2
  init_goal_std: 0.2
  init_weight_std: 0.05
  chunk_episodes: 128
learner_options:
  gamma_per_dim: 0.04
  local_features: squares
  ridge_scale: 0.0001
  query_chunk: 300
  query_threads: 1
  jitter_scale: 1.0e-10
  psd_tolerance: 1.0e-10
  cecer_bisection_steps: 50
  entropy_reference: memory
  entropy_target: covariance
  entropy_rule: bound
  entropy_uniform_share: 0.0
  cecer_max_expansion: 0.0
  moment_weight_floor: 1.0e-30
  fit_threads: 1
  epsilon: 0.5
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
schedule:
  initial: 3000
  per_iteration: 600
  keep: 3000
  iterations: 500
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
