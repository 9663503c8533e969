# SAC hyperparameters keyed by env id; the format is documented in training/config.py.
# Floats are written 1.0e-3 (YAML 1.1 reads 1e-3 as a string).

Pendulum-v1:            # rl-baselines3-zoo's tuned entry, with smaller networks (a 0.3 MB model file)
  n_timesteps: 20000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  policy_kwargs:
    net_arch: [64, 64]

RusCardiac-v0: &rus_scan   # shared by the suite's probe-scanning envs (same 3-D action, same observation modes)
  n_timesteps: 100000
  n_envs: 2
  policy: MlpPolicy
  normalize: true       # image keys are never normalised (training/envs.py)
  normalize_kwargs: {norm_obs: true, norm_reward: false}
  buffer_size: 100000  # features only; the image modes below use 10 k
  learning_starts: 2000
  batch_size: 256
  learning_rate: 3.0e-4
  gamma: 0.98
  tau: 0.02
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
  policy_kwargs:
    net_arch: [256, 256]
  obs_modes:
    dict:
      policy: MultiInputPolicy
      buffer_size: 10000   # 128² images: ≈ 330 MB (obs + next obs)
      policy_kwargs:
        features_extractor_class: UltrasoundExtractor
        features_extractor_kwargs: {image_dim: 128, features_hidden: [64, 64]}
    image:
      policy: CnnPolicy
      buffer_size: 10000   # 128² images: ≈ 330 MB (obs + next obs)
      policy_kwargs:
        features_extractor_class: UltrasoundExtractor
        features_extractor_kwargs: {image_dim: 128}

# Huang's sweep: the same action and observation modes as RusCardiac-v0; episodes are one sweep (~700 steps)
RusSweep3D-v0:
  <<: *rus_scan

# RusForensic-v0 and RusMuscle-v0: the same 3-D probe action and observation modes as RusCardiac-v0; the
# shared scanning defaults (not tuned for these tasks yet)
RusForensic-v0:
  <<: *rus_scan

RusMuscle-v0:
  <<: *rus_scan
