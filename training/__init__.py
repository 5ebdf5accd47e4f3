"""Training of agv-rl's PPO zone-order policies (configs in training/configs/)."""
