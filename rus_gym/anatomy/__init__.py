"""rus_gym.anatomy."""
