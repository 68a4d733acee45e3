# Swap the architecture of any config: --config configs/quickstart.yaml --config configs/models/pilotnet.yaml
# PilotNet's 5x5 stride-2 stack needs the full 96x96 frame (the quickstart resizes to 48), and it
# regresses its steering, so there are no classes for the quickstart's argmax collection to read.
model:
  class_path: dagger_lightning.models.PilotNetPolicy
  init_args:
    input_size: 96
dagger:
  collect_decode: null
