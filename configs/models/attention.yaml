# Swap the architecture of any config: --config configs/quickstart.yaml --config configs/models/attention.yaml
model:
  class_path: dagger_lightning.models.AttentionPolicy
