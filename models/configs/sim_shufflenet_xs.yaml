# The shipped default model: ShuffleNetV2 x0.5 CPU variant trained from scratch on simulator data.
# Data: `forksense sim generate --out data/sim_train --sequences 10 --frames 20 --seed 11`
# (runs 0-7 train, runs 8-9 = other yard layouts = validation). Final test: data/sim_test (seed 12).
name: forksense_xs
backbone: shufflenet_xs
attention: normalised  # resolution-independent scale: trains on crops, runs on full scans, fp16-safe
num_classes: 10
height: 128
width: 2048
out_dir: runs/sim_xs
device: auto
threads: 1  # measured: under the shared 2-core load (load avg 5-7) one thread trains 2-3x faster than two
seed: 0
data:
  root: data/sim_train
  train_split: train
  valid_split: test
  normals: forward
  crop_width: 256
  roll: true
  flip_probability: 0.5
  focus_classes: [person, forklift, car, lane_marking]
  focus_probability: 0.5
  stats_frames: 64
  valid_max_frames: 12
loss:
  ce_weight: 1.0
  tversky_weight: 1.0
  alpha: 0.3
  beta: 0.7
  class_weights: auto
optim:
  lr: 0.001
  batch_size: 8
  epochs: 40
  plateau_patience: 3
  plateau_factor: 0.5
