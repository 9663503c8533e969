# PPO for RusSweep3D-v0 on features, residual on Huang's two-sensor rule (issue #15): the shipped agent's run.
# Against ppo.yml's shared scanning entry: exploration starts small (log_std_init −2.3, σ ≈ 0.1 of the action
# range). A residual of σ = 0.37 (ppo.yml's −1.0) on the depth presses the probe past the 15 N abort within
# 20–90 steps, and each short episode then costs a reset onto a new subject; σ = 0.1 keeps the whole sweep
# (~1,200 steps) and already fills more of the target (coverage 0.44 → 0.49 on train subjects 0–3).
RusSweep3D-v0:
  n_timesteps: 300000
  n_envs: 2
  policy: MlpPolicy
  normalize: true
  normalize_kwargs: {norm_obs: true, norm_reward: true}
  n_steps: 2048         # × 2 envs ≈ 3.5 sweeps per update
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
    log_std_init: -2.3
