# smoke: CI. A 300-frame synthetic set (`frustal synth --frames 300`), the six strategies, finishing in
# under 2 minutes on 2 cores. Not a measurement: it proves every piece runs end to end.
data:
  perfect_split: [31500, 3000, 6000]
  pool_max: 1200
  val_max: 150
  test_max: 300
extract:
  frustum: {size: 24, context: 2}
net: {channels: 8, n_conv: 4, pool: max, pool_out: 4, pool_after: 1, fc: 32, n_fc: 3, dropout: 0.5}
train: {epochs: 4, batch_size: 64, lr: 0.002, weight_decay: 0.0001, box_weight: 10.0, patience: 0}
loop:
  initial_per_class: 10
  query_size: 25
  steps: 3
  mc_samples: 10
  ensemble_members: 3
  ensemble_strategy: sequential
workers: 2
