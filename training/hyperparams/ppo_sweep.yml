# Search space of `python -m training.sweep --algo ppo --space training/hyperparams/ppo_sweep.yml`
# (format: training/sweep.py). Each key is a PPO constructor argument, searched around the env's entry in
# training/hyperparams/ppo.yml; the objective is the mean val return of a trial's last evaluation.
# Floats are written 1.0e-3 (YAML 1.1 reads 1e-3 as a string).
timesteps: 100000       # per trial (RusCardiac-v0: ~330 episodes of one path; --timesteps overrides)
evaluations: 4          # val evaluations per trial: 3 during training, 1 of the final model (the objective)
eval_episodes: 5
space:
  learning_rate: {loguniform: [3.0e-5, 1.0e-3]}
  gamma: {uniform: [0.95, 0.995]}
  gae_lambda: {uniform: [0.9, 0.99]}
  ent_coef: {loguniform: [1.0e-5, 1.0e-2]}
  clip_range: {uniform: [0.1, 0.3]}
  n_epochs: {int: [5, 15]}
  batch_size: {choice: [128, 256]}
