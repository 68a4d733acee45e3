# Swap the architecture of any config: --config configs/quickstart.yaml --config configs/models/feedforward.yaml
model:
  class_path: dagger_lightning.models.FeedForwardPolicy
