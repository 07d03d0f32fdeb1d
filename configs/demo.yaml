# demo: what `make demo` runs on its 800-frame synthetic set (`frustal synth --frames 800`): the paper's
# first setting with random, Softmax + Entropy and MC-dropout + Entropy, 2 repeats, in minutes on 2 cores.
# Uncertainty sampling beats random only once the network is past its weak start and each batch is small
# next to the labelled set (results/README.md), so the run starts from 200 labels a class (every Truck, Tram
# and Misc of the pool) and adds 100 a step; the net has quick's head (3 FC x 256, dropout after the trunk)
# on small S=24 maps, and T=10, E=3 keep scoring cheap.
data:
  perfect_split: [31500, 3000, 6000]
  pool_max: 0
  val_max: 200
  test_max: 0
extract:
  frustum: {size: 24, context: 2}
net: {channels: 16, n_conv: 4, pool: max, pool_out: 4, pool_after: 1, fc: 256, n_fc: 3, dropout: 0.5,
      init: kaiming}
train: {epochs: 20, min_epochs: 1, batch_size: 32, lr: 0.001, weight_decay: 0.0001, box_weight: 30.0,
        patience: 0, val_max: 200, optimizer: adamw, lr_schedule: cosine, box_bias_init: true}
loop:
  initial_per_class: 200
  query_size: 100
  steps: 5
  mc_samples: 10
  ensemble_members: 3
  ensemble_strategy: sequential
  min_updates: 200
  max_epochs: 60
workers: 2
