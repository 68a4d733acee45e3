# Behaviour cloning at the quickstart's label budget: the same machinery with beta = 1
# in every round, so DAgger and BC compare at equal numbers of expert labels.
# python -m dagger_lightning fit --config configs/quickstart.yaml --config configs/bc.yaml
dagger:
  beta: constant
  beta_value: 1.0
trainer:
  default_root_dir: runs/bc
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args:
      project: dagger_lightning
      name: bc
      offline: true
