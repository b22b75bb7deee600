# Second phase of the edge-CPU model: resumed from runs/sim_edge/last.pt (same weights, optimizer and
# InputSpec) on data of the realistic simulator, with model selection afresh on its validation runs:
#   forksense train models/configs/sim_edge_phase2.yaml --resume --new-validation
# Data: models/shipped/EVAL.md ("how to reproduce").
name: forksense_edge
backbone: shufflenet_edge
attention: lite
num_classes: 10
height: 128
width: 2048
out_dir: runs/sim_edge
device: auto
threads: 1  # under the shared 2-core load one thread trains faster than two (models/README.md)
seed: 0
data:
  root: data/sim2_mix
  train_split: train
  valid_split: test
  normals: forward
  crop_width: 256
  roll: true
  flip_probability: 0.5
  focus_classes: [person, forklift, car, lane_marking, vegetation]
  focus_probability: 0.6
  stats_frames: 64
  valid_max_frames: 8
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
  alpha: 0.5  # persons: false positives weigh as much as misses (the shipped model's failure was FPs)
  beta: 0.5
  class_weights: auto
optim:
  lr: 0.002
  batch_size: 8
  epochs: 200
  max_steps_per_epoch: 10  # a checkpoint and a validation every 10 steps
  plateau_patience: 8
  plateau_factor: 0.5
  autocast: none  # bf16 autocast measured 8x slower per step for this network on this CPU
  max_minutes: 16
