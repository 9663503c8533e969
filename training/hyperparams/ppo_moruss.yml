# PPO for RusForensic-v0 on features, residual on MORUSS's P force law at 2.5 N (issue #16). Against ppo.yml's
# shared scanning entry: exploration starts small, log_std_init −1.6 (σ ≈ 0.2 of the action range: 2 mm of the
# 10 mm depth range — a momentary offset, 3 N at 1.5 N/mm, far from the 15 N abort — and 0.2° of tilt per
# step). σ = 0.3 pressed the probe past the 15 N abort within 2–300 steps on train subjects 0–2; σ = 0.1 never
# fanned far enough to find the coverage that fanning gives. Episodes are one target's boustrophedon (750–3,800
# steps), so an update holds about two of them.
RusForensic-v0:
  n_timesteps: 200000
  n_envs: 2
  policy: MlpPolicy
  normalize: true
  normalize_kwargs: {norm_obs: true, norm_reward: true}
  n_steps: 2048
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    activation_fn: Tanh
    log_std_init: -1.6
