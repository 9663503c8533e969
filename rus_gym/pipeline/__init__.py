"""rus_gym.pipeline."""
