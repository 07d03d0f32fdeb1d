# demo: what `make demo` runs on its 300-frame synthetic set (`frustal synth --frames 300`, ~2300
# ground-truth objects): the six strategies, 2 repeats, in a few minutes on 2 cores. Bigger than smoke
# where it matters for a readable report: smoke's networks never leave the majority-class plateau (every
# curve flat at the Small Vehicle share), so here the nets are wider (16 kernels, FC 64) and train for at
# least 250 optimiser steps, which takes the fully trained reference to ~0.92 accuracy on this data.
# A picture of the pipeline, not a measurement: the quick profile reproduces the paper's ordering.
data:
  perfect_split: [31500, 3000, 6000]
  pool_max: 1200
  val_max: 150
  test_max: 300
extract:
  frustum: {size: 24, context: 2}
net: {channels: 16, n_conv: 4, pool: max, pool_out: 4, pool_after: 1, fc: 64, n_fc: 3, dropout: 0.5,
      init: kaiming}
train: {epochs: 25, batch_size: 32, lr: 0.002, weight_decay: 0.0001, box_weight: 10.0, patience: 0,
        optimizer: adamw, lr_schedule: cosine, box_bias_init: true}
loop:
  initial_per_class: 10
  query_size: 25
  steps: 8
  mc_samples: 10
  ensemble_members: 3
  ensemble_strategy: sequential
  min_updates: 250
  max_epochs: 60
workers: 2
