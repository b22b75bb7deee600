name: forksense_edge
backbone: shufflenet_edge
attention: lite
num_classes: 10
height: 128
width: 2048
out_dir: runs/sim_edge_yards
device: auto
threads: 1
seed: 0
data:
  root: data/sim_yards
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
  - vegetation
  focus_probability: 0.6
  stats_frames: 64
  valid_max_frames: 24
  randomise:
    probability: 0.8
    gain_min: 0.25
    gain_max: 1.5
    gamma_min: 0.7
    gamma_max: 1.5
    mount_deg: 2.0
    mount_height_m: 0.1
    range_noise_m: 0.03
    pixel_dropout: 0.1
    beam_dropout: 0.02
  person_frame_weight: 3.0
loss:
  ce_weight: 1.0
  tversky_weight: 1.0
  alpha: 0.5
  beta: 0.5
  class_weights: auto
optim:
  lr: 0.002
  batch_size: 8
  epochs: 1000
  max_steps_per_epoch: 40
  plateau_patience: 5
  plateau_factor: 0.5
  weight_decay: 0.0
  autocast: none
  max_minutes: 45.0
init:
  checkpoint: runs/sim_edge/best.pt
  backbone_weights: null
