# Table 1's dropout variant: the paper chose 0.1 from 0.1, 0.2 and 0.25.
model:
  init_args:
    dropout: 0.1
