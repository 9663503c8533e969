"""rus_gym.control."""
