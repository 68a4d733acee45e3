# Swap the architecture of any config: --config configs/quickstart.yaml --config configs/models/pilotnet.yaml
model:
  class_path: dagger_lightning.models.PilotNetPolicy
