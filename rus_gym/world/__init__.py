"""rus_gym.world."""
