name: forksense_xs
backbone: shufflenet_xs
attention: normalised
num_classes: 10
height: 128
width: 2048
out_dir: runs/sim_xs
device: auto
threads: 1
seed: 0
data:
  root: data/sim_train
  train_split: train
  valid_split: test
  cache_dir: null
  normals: forward
  crop_width: 256
  roll: true
  flip_probability: 0.5
  focus_classes:
  - person
  - forklift
  - car
  - lane_marking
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
  max_steps_per_epoch: null
  plateau_patience: 3
  plateau_factor: 0.5
  weight_decay: 0.0
init:
  checkpoint: null
  backbone_weights: null
