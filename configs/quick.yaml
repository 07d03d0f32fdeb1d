# quick: the paper's experiment scaled down to a 2-core CPU. Budget: the six-strategy grid of the first
# setting x 3 repeats in 90 minutes (2 cores = 10800 core-seconds) and random + ensemble-entropy x 3 of
# the second setting in 30 minutes (3600 core-seconds).
#
# Cost model (CPU time, measured with time.process_time on this machine, one thread, batch 32):
#   paper net at S=32                          7.9 ms per sample-epoch
#   same widths, pooling after conv 1 (below)  1.1 ms per sample-epoch
# A grid step trains 42 networks (random, softmax, 2 x MC: 1 each; 2 x ensemble: 5 each; x 3 repeats).
# With n0 = 20/class (<= 100), k = 60 per step and K = 18 steps a network sees
# sum_j (n0 + j k) = 19 * 100 + 60 * 171 = 12160 labelled samples over the run, x <= 10 epochs (early
# stopping, patience 3) = ~122k sample-epochs = ~134 core-s; x 42 = ~5600 core-s, + MC/ensemble pool
# scoring (~1.5 core-s per pass over 4000 samples), test passes, the full reference (4000 x ~10 epochs)
# and start-up: ~7000 core-s, inside 10800 with a margin for a loaded machine. The second setting:
# 18 networks a step (1 + 5, x 3) = ~2400 core-s + scoring, inside 3600.
#
# Scale chosen and why:
# - S=32 maps (paper 100): the synthetic objects' silhouettes survive at 32 px; cost falls ~10x.
# - The paper's widths (4 conv x 32 kernels, 3 FC x 256, dropout 0.5 after the trunk) but the pooling
#   right after conv 1 (detector's pool_after=1 speed option): 7x cheaper; MC-dropout and ensembles
#   see the same head as in the paper, which is where the uncertainty comes from.
# - Pool of 4000 samples (paper 31500), test 1500 (6000), val 400 (3000): the pool stays ~3x larger than
#   the final labelled set (n0 + 18 x 60 = ~1180, the paper ends at 13000 of 31500), so the query has a
#   real choice and the labelled fraction covers the paper's range where AL helps (10-40% of the pool).
# - 20 per class to start (paper 200) and 60 per step (200): the ratio step/initial set is kept
#   (k = 3 n0 / 5 ~ paper's 200 / 1000 x 3); 18 steps (60) so that random approaches the fully trained
#   network by the end and the label-saving at "within 2% of full" can be read off.
# - T=20 and E=5 as in the paper: estimator quality is the subject of the comparison.
# - min_updates 150: a labelled set of 100 would otherwise get ~30 optimiser steps only.
# Data: the first setting needs ~6000 ground-truth objects (a ~900-frame synthetic set, or a
# KITTI-size one, capped by pool_max/val_max/test_max).
data:
  perfect_split: [31500, 3000, 6000]
  pool_max: 4000
  val_max: 400
  test_max: 1500
extract:
  frustum: {size: 32, context: 2}
net: {channels: 32, n_conv: 4, pool: max, pool_out: 8, pool_after: 1, fc: 256, n_fc: 3, dropout: 0.5}
train: {epochs: 10, batch_size: 32, lr: 0.001, weight_decay: 0.0001, box_weight: 10.0, patience: 3,
        val_max: 400}
loop:
  initial_per_class: 20
  query_size: 60
  steps: 18
  mc_samples: 20
  ensemble_members: 5
  ensemble_strategy: sequential
  min_updates: 150
  max_epochs: 60
workers: 2
