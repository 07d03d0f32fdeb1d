# quick: the paper's experiment scaled down to a 2-core CPU. Budget: the six-strategy grid of the first
# setting x 3 repeats in 90 minutes (2 cores = 10800 core-seconds) and random + ensemble-entropy x 3 of
# the second setting in 30 minutes (3600 core-seconds).
#
# Cost model (CPU time, time.process_time, one thread, batch 32, measured on this 2-core machine while
# it was heavily shared, so +-2x):
#   paper net at S=32                                  ~7.9 ms per sample-epoch
#   pooling after conv 1, 32 kernels                   ~1.1-3.0 ms
#   pooling after conv 1, 16 kernels (below)           ~0.7 ms
# A grid step trains 42 networks (random, softmax, 2 x MC: 1 each; 2 x ensemble: 5 each; x 3 repeats).
# Training recipe (session 3): He initialisation, the box output started at the mean target, AdamW with a
# cosine learning rate, 20 epochs, no early stopping (the last epoch's weights), box weight 30. With
# torch's default initialisation a 100-sample labelled set sat on the uniform-prediction plateau for
# hundreds of updates (step-0 test accuracy 0.02-0.03 in 3 of 3 seeds after 200 updates, the earlier
# quick grid's random r2 0.03), which is why the old recipe needed 30 epochs and min_updates 300; the
# new one gives 0.63-0.72 after 200 updates on the same set. A 3-strategy, 1-repeat trial of this recipe
# on the earlier grid's stores: reference 0.943, random 0.921 at 1000 labels, MC-dropout + Entropy 0.926
# at 640, ~15 s a training.
# With n0 = 20/class (<= 100), k = 60 and K = 15 a network sees sum_j (n0 + j k) = 16 * 100 + 60 * 120 =
# 8800 labelled samples over the run, x 20 epochs (more for the small early sets: min_updates 200) =
# ~200k sample-epochs; measured ~15 core-s a training on the quiet machine, so ~16 x 14 trainings x 15 s
# = ~3400 core-s a repeat, x 3 = ~10000 of the 10800 with pool scoring. Measured (session 3, this
# recipe): the first setting's grid took 9419 core-s (results/quick-perfect/time.txt); the session-2
# grid (old recipe, 30 epochs) 9921, and that session's second-setting grid 4234 (budget 3600).
#
# Scale chosen and why:
# - S=32 maps (paper 100): the synthetic objects' silhouettes survive at 32 px; cost falls ~10x.
# - 4 conv layers of 16 kernels (paper 32) with the pooling right after conv 1 (detector's pool_after=1
#   speed option), 3 FC x 256 and dropout 0.5 after the trunk as in the paper: MC-dropout and the
#   ensembles see the paper's head, which is where the uncertainty comes from.
# - Pool of 4000 samples (paper 31500), test 1500 (6000), val 400 (3000): the pool stays ~4x larger than
#   the final labelled set (n0 + 15 x 60 = ~1000; the paper ends at 13000 of 31500), so the query has a
#   real choice and the labelled fraction covers the paper's range where AL helps (5-30% of the pool).
# - 20 per class to start (paper 200) and 60 per step (200), 15 steps (60).
# - T=20 and E=5 as in the paper: estimator quality is the subject of the comparison.
# Data: the first setting needs ~6000 ground-truth objects (a ~900-frame synthetic set, or a
# KITTI-size one, capped by pool_max/val_max/test_max).
data:
  perfect_split: [31500, 3000, 6000]
  pool_max: 4000
  val_max: 400
  test_max: 1500
extract:
  frustum: {size: 32, context: 2}
net: {channels: 16, n_conv: 4, pool: max, pool_out: 8, pool_after: 1, fc: 256, n_fc: 3, dropout: 0.5,
      init: kaiming}
train: {epochs: 20, min_epochs: 1, batch_size: 32, lr: 0.001, weight_decay: 0.0001, box_weight: 30.0,
        patience: 0, val_max: 400, optimizer: adamw, lr_schedule: cosine, box_bias_init: true}
loop:
  initial_per_class: 20
  query_size: 60
  steps: 15
  mc_samples: 20
  ensemble_members: 5
  ensemble_strategy: sequential
  min_updates: 200
  max_epochs: 60
workers: 2
