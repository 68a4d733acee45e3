"""DAgger: beta schedules, mixed-policy rollouts and the training-loop callback."""
