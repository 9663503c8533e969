"""rus_gym.ultrasound."""
