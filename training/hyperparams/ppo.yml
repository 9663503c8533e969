# PPO hyperparameters keyed by env id; the format is documented in training/config.py.
# Floats are written 1.0e-3 (YAML 1.1 reads 1e-3 as a string).

Pendulum-v1:            # rl-baselines3-zoo's tuned entry
  n_timesteps: 100000
  n_envs: 4
  policy: MlpPolicy
  normalize: true
  n_steps: 1024
  gae_lambda: 0.95
  gamma: 0.9
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 1.0e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4

RusCardiac-v0: &rus_scan   # shared by the suite's probe-scanning envs (same 3-D action, same observation modes)
  n_timesteps: 200000
  n_envs: 2
  policy: MlpPolicy
  normalize: true       # image keys are never normalised (training/envs.py)
  normalize_kwargs: {norm_obs: true, norm_reward: true}
  n_steps: 512          # × 2 envs = 1024 steps per update
  batch_size: 128
  n_epochs: 10
  gamma: 0.98
  gae_lambda: 0.95
  learning_rate: lin_3.0e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs:
    net_arch: {pi: [64, 64], vf: [64, 64]}
    activation_fn: Tanh
    log_std_init: -1.0
  obs_modes:
    features:           # the shipped agent's mode: 93 features incl. a 5-step memory and a 6 × 8 sector grid
      n_steps: 1024     # × 2 envs ≈ 7 episodes of one path per update
      batch_size: 256
      learning_rate: 3.0e-4
      gamma: 0.98
      ent_coef: 0.001
    dict:
      policy: MultiInputPolicy
      policy_kwargs:
        features_extractor_class: UltrasoundExtractor
        features_extractor_kwargs: {image_dim: 128, features_hidden: [64, 64]}
        activation_fn: ReLU
    image:
      policy: CnnPolicy
      policy_kwargs:
        features_extractor_class: UltrasoundExtractor
        features_extractor_kwargs: {image_dim: 128}
        activation_fn: ReLU

# Huang's sweep: the same action and observation modes as RusCardiac-v0; episodes are one sweep (~700 steps)
RusSweep3D-v0:
  <<: *rus_scan

# RusForensic-v0 and RusMuscle-v0: the same 3-D probe action and observation modes as RusCardiac-v0; the
# shared scanning defaults (not tuned for these tasks yet)
RusForensic-v0:
  <<: *rus_scan

RusMuscle-v0:
  <<: *rus_scan
