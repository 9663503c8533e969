# PPO for RusCardiac-v0 on features, rewarded for the visible heart area (issue #14): the shipped agent's run.
# Against ppo.yml's features entry: a wider net for the 97 features (incl. the 6 × 8 sector grid and the heart prior), more
# exploration (log_std_init −0.5, ent_coef 0.005) — a random walk of the tilts already sees 24 % more heart
# than the paper's law on val subjects, so the search must be tried — and the format of training/config.py.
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
  ent_coef: 0.005
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: Tanh
    log_std_init: -0.5
