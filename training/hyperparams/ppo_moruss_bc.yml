# PPO fine-tuning for RusForensic-v0 after behaviour cloning (training.bc) of scripted:fan_sweep, the sonographer's
# out-of-plane sweep with a proportional depth term (policies.scripted):
#   python -m training.train --algo ppo --env RusForensic-v0 --hyperparams training/hyperparams/ppo_moruss_bc.yml \
#       --bc-expert scripted:fan_sweep --bc-timesteps 150000 …
# Against ppo_moruss.yml (a policy starting from the law): the cloned policy already sweeps, so exploration and the
# step size are smaller — log_std_init −2.0 (σ ≈ 0.14 of the action range: 1.4 mm of depth, 0.07° of tilt per
# step) and learning rate 1e-4 — to refine the sweep rather than unlearn it in the first updates (the critic is
# fitted during cloning too).
RusForensic-v0:
  n_timesteps: 400000
  n_envs: 2
  policy: MlpPolicy
  normalize: true
  normalize_kwargs: {norm_obs: true, norm_reward: true}
  n_steps: 2048
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 1.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    activation_fn: Tanh
    log_std_init: -2.0
