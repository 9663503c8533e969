"""rus_gym.envs."""
