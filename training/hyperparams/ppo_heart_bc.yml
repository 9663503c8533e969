# PPO fine-tuning for RusCardiac-v0 on features after behaviour cloning (training.bc) of scripted:heart_steer, the
# aim of both tilts at the plan's heart prior with half the ISC kept (policies.scripted):
#   python -m training.train --algo ppo --env RusCardiac-v0 --hyperparams training/hyperparams/ppo_heart_bc.yml \
#       --bc-expert scripted:heart_steer --bc-timesteps 100000 …
# Against ppo_heart.yml (a policy starting from the law): the cloned policy already aims at the heart, so the
# exploration and the step size are smaller — log_std_init −2.0 (σ ≈ 0.14 of the action range: 0.27° of tilt and
# 0.7 mm of depth per step) and learning rate 1e-4 — to refine the aim rather than unlearn it in the first updates
# (the critic is fitted during cloning too); the net is ppo_heart.yml's.
RusCardiac-v0:
  n_timesteps: 300000
  n_envs: 2
  policy: MlpPolicy
  normalize: true
  normalize_kwargs: {norm_obs: true, norm_reward: true}
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: 1.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [128, 128], vf: [128, 128]}
    activation_fn: Tanh
    log_std_init: -2.0
