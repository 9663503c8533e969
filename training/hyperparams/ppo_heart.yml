# PPO for RusCardiac-v0 on features, rewarded for the visible heart area (issue #14): the shipped agent's run.
# Against ppo.yml's features entry: a wider net for the 97 features (incl. the 6 × 8 sector grid and the heart
# prior), and little exploration noise (log_std_init −1.5, no entropy bonus): a scripted steer towards the heart
# prior at a quarter of the per-step tilt limit sees 14 % more heart on val at the law's force (a scratch script;
# figures in issue #14's notes), while the earlier run's noise (log_std_init −0.5, ent_coef 0.005) taught tilts
# at the limit and 1.1 N force RMSE.
RusCardiac-v0:
  n_timesteps: 500000
  n_envs: 2
  policy: MlpPolicy
  normalize: true
  normalize_kwargs: {norm_obs: true, norm_reward: true}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: Tanh
    log_std_init: -1.5
