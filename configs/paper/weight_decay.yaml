# Table 1/2's L2 variant: the paper's "decay rate of 10%".
model:
  init_args:
    weight_decay: 0.1
