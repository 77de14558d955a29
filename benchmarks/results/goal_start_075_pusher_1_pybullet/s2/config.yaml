method: replan
task: pusher_1
sim: pybullet
seed: 2
num_envs: 1
sim_backend: auto
budget:
  name: quick
  exploration_episodes: 40
  representation_steps: 3000
  representation_batch: 16
  epochs: 150
  episodes_per_epoch: 2
  random_epochs: 3
  policy_updates_per_epoch: 200
  rem_steps_per_epoch: 100
  batch_size: 256
  eval_goals: 10
  eval_every: 25
  horizon: null
  image_size: 64
  epochs_long_tasks: null
  diagnose_episodes: 16
  diagnose_grid: 10
random_action_p: 0.2
exploration_object_starts: start_or_goal
exploration_goal_start_probability: 0.75
curiosity_enabled: true
latent_scaling: parts
drm_init_from: ''
drm:
  image_size: 64
  cell_px: 16
  glimpse_px: 16
  z_bg: 2
  z_ro_mask: 8
  z_ro_rgb: 8
  z_what: 16
  sigma: 0.15
  alpha_inter: 1.0
  alpha_intra: 0.1
  pres_prior_start: 0.1
  pres_prior_end: 0.01
  pres_anneal_steps: 4000
  tau_start: 2.5
  tau_end: 0.5
  tau_anneal_steps: 20000
  scale_prior_mean: -2.0
  scale_prior_std: 0.1
  shift_prior_std: 1.0
  bg_warmup_steps: 0
  object_kl_warmup_steps: 2000
  alpha_warmup_steps: 400
  pres_warmup_steps: 400
  where_warmup_steps: 0
  restarts: 0
  restart_check_step: 1250
  bg_decode_px: 4
  robot_rgb_decode_px: 16
  bg_static: true
  bg_static_learned: true
  what_clusters: 4
  object_max_near_robot: 0.25
  lr_fg: 0.001
  lr_bg: 0.001
  grad_clip: 1.0
  robot_branch: true
rem:
  hidden: 256
  lr: 0.001
  batch_size: 256
  positive_steps: null
  negative_factor: 2.0
curiosity:
  beta: 0.2
  alpha: 0.8
  capacity: 200
  novelty_threshold: 0.0
  replace_p: 1.0
  reset_each_episode: true
planner:
  n_subgoals: 3
  population: 256
  elites: 25
  iterations: 10
  init_std: 1.0
  min_std: 0.05
  min_of_hops: false
td3:
  hidden:
  - 256
  - 256
  lr_actor: 0.0003
  lr_critic: 0.0003
  tau: 0.005
  gamma: 0.99
  policy_noise: 0.2
  noise_clip: 0.5
  policy_delay: 2
  exploration_noise: 0.1
  action_l2: 0.0
  target_clip: null
her:
  capacity_episodes: 2000
  future_p: 0.7
  generated_p: 0.1
vae:
  image_size: 64
  latent_dim: 4
  beta: 0.078125
  lr: 0.001
  decoder_width: 64
tdm:
  hidden:
  - 256
  - 256
  lr_actor: 0.0003
  lr_critic: 0.0003
  polyak: 0.005
  policy_noise: 0.2
  noise_clip: 0.5
  policy_delay: 2
  max_tau: null
  vectorized: true
  distance_scale: null
  updates_per_epoch: null
leap:
  n_subgoals: 3
  population: 1000
  elites: 50
  iterations: 15
  init_std: 1.5
  min_std: 0.05
  prior_weight: 0.1
  reproject: plan
ris:
  hidden:
  - 256
  - 256
  lr_critic: 0.001
  lr_actor: 0.0001
  lr_subgoal: 0.0001
  alpha: 0.1
  lam: 0.1
  epsilon: 0.0001
  n_prior_subgoals: 10
  gamma: 0.99
  polyak: 0.005
  log_std_bounds:
  - -20.0
  - 2.0
  distance_clip: null
  batch_size: null
drgrl:
  slots: 4
  reward_attributes:
  - where
  reward_norm: l2
  generated_goals: recombine
  appearance_sample: 800
