"""cast-rllib."""
