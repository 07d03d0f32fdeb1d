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
# Epochs: a 300-sample labelled set needs ~30 epochs (~300 optimiser steps) before the network leaves the
# "always Small Vehicle" plateau (16 epochs: test accuracy 0.767 = the majority share; 33 epochs: 0.903;
# the full 1600-sample pool: 0.912), hence epochs 30, min_epochs 25 (early stopping on the plateau
# otherwise ends a third of the trainings there: a 6-step run showed 5 s trainings stuck at 0.767 next
# to 25 s ones at 0.87-0.90), patience 5, min_updates 300.
# With n0 = 20/class (<= 100), k = 60 and K = 15 a network sees sum_j (n0 + j k) = 16 * 100 + 60 * 120 =
# 8800 labelled samples over the run, x ~30 epochs = ~264k sample-epochs = ~185 core-s; x 42 = ~7800
# core-s, + pool scoring (MC: trunk once, ~0.3 ms a sample; ensembles: 5 passes) and test passes per
# step, the full reference and start-up: ~9000 core-s of the 10800. The second setting (3 classes:
# n0 <= 60; 18 networks a step) ~3300 core-s of 3600. NOT yet verified end to end: the first
# measurement (below, the report) ran on a 300-frame set while the machine was shared by six jobs.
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
net: {channels: 16, n_conv: 4, pool: max, pool_out: 8, pool_after: 1, fc: 256, n_fc: 3, dropout: 0.5}
train: {epochs: 30, min_epochs: 25, batch_size: 32, lr: 0.001, weight_decay: 0.0001, box_weight: 10.0,
        patience: 5, val_max: 400}
loop:
  initial_per_class: 20
  query_size: 60
  steps: 15
  mc_samples: 20
  ensemble_members: 5
  ensemble_strategy: sequential
  min_updates: 300
  max_epochs: 60
workers: 2
