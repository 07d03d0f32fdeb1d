# quick: the paper's experiment scaled down to a 2-core CPU. Budget: the six-strategy grid of the first
# setting x 3 repeats in 90 minutes (2 cores = 10800 core-seconds) and random + ensemble-entropy x 3 of
# the second setting in 30 minutes (3600 core-seconds). Stores are built once per run and not counted.
#
# Session 5: the paper's start (200 a class) and step (200), fewer steps. The earlier quick profile
# (20 a class, 60 a step, 15 steps, pool 4000) sat where the paper's effect does not exist: uncertainty
# sampling lost to random at every step from 160 to 400 labels (results/archive/s3-quick-perfect).
# Two pilots (results/archive/pilots-session4.md) showed why: while the network is weak and each batch
# is large next to the labelled set (60 on 100-250), top-k picks one confusable mode at a time (38 far
# "ignored" objects, then 45 vans). From the paper's start of 1000 labels with 200 a step, every uncertainty
# strategy was above random at 1800 labels.
#
# Cost model (one thread, batch 32, quiet machine): one network at these settings trains ~75k
# sample-epochs a minute (benchmarks: 5000 samples x 20 epochs in 67.6 s). With n0 = 1000, k = 200 and
# K = 6 a network trains on sum_j (n0 + j k) = 7 x 1600 = 11200 labelled samples over the run, x 20
# epochs = 224k sample-epochs = ~150 core-s; pool scoring (12000 samples: 1 pass, T = 20 head passes, or
# 5 members) adds ~5-15 s a step. A repeat is ~150 (random) + 3 x ~240 + 2 x ~800 (the ensembles) =
# ~2500 core-s; x 3 = ~7500, plus the reference on the whole pool (~160). The second setting: 3 x (150 +
# 800) = ~2900 core-s.
# Measured (session 5, results/quick-*/time.txt): the first setting's grid 9074 core-s including
# building its stores, wall 1 h 21 min; the second setting's 3769 including ~700 for the detector pass
# that builds its stores, wall 35 min.
#
# Scale chosen and why:
# - S=32 maps (paper 100): the synthetic objects' silhouettes survive at 32 px; cost falls ~10x.
# - 4 conv layers of 16 kernels (paper 32) with the pooling right after conv 1 (detector's pool_after=1
#   speed option), 3 FC x 256 and dropout 0.5 after the trunk as in the paper: MC-dropout and the
#   ensembles see the paper's head, which is where the uncertainty comes from.
# - The paper's start (200 a class) and step (200); 6 steps (paper 60), so a run ends at 2200 labels.
# - Pool of 12000 samples (paper 31500), test 6000 (as the paper), val 400 (3000): the run ends at 18% of
#   the pool labelled, inside the paper's range where active learning helps most (its Fig. 3 gains are
#   largest below 20%).
# - T=20 and E=5 as in the paper: estimator quality is the subject of the comparison.
# - Second setting at the detector card's score 0.5 (data.pretrained_min_score; the card itself keeps 0.13
#   for Table II's recall): the score whose train-split pool is nearest the paper's 17,221 samples
#   (Sec. IV-B). On the KITTI-size synthetic set's 3740 train frames: 0.4 -> 20,909, 0.5 -> 17,423,
#   0.6 -> 13,933; 0.13 -> 82,466 (22 a frame), where two thirds of the test set are Background and a
#   quarter the IoU 0.2-0.5 band that no pool sample stands for. Chosen by that count (session 11; one
#   grid at 0.5 was known from session 9, and a replication with new seeds was pre-registered before it
#   ran: results/README.md). The first setting ignores the key.
# Data: the first setting needs ~15500 ground-truth objects (a ~2600-frame synthetic set; the published
# run used the KITTI-size `frustal synth DATA --frames 7481 --seed 2026`), the second ~1000 train-split
# frames for its pool.
data:
  perfect_split: [31500, 3000, 6000]
  pool_max: 12000
  val_max: 400
  test_max: 6000
  pretrained_min_score: 0.5          # second setting: the paper's pool size (header)
extract:
  frustum: {size: 32, context: 2}
net: {channels: 16, n_conv: 4, pool: max, pool_out: 8, pool_after: 1, fc: 256, n_fc: 3, dropout: 0.5,
      init: kaiming}
train: {epochs: 20, min_epochs: 1, batch_size: 32, lr: 0.001, weight_decay: 0.0001, box_weight: 30.0,
        patience: 0, val_max: 400, optimizer: adamw, lr_schedule: cosine, box_bias_init: true}
loop:
  initial_per_class: 200
  query_size: 200
  steps: 6
  mc_samples: 20
  ensemble_members: 5
  ensemble_strategy: sequential
  min_updates: 200
  max_epochs: 60
workers: 2
