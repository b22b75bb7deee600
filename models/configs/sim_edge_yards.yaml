# The edge-CPU model on many yards: shufflenet_edge fine-tuned from the 320-step candidate
# (runs/sim_edge/best.pt, models/configs/sim_edge.yaml then sim_edge_phase2.yaml) on 2,048 training
# scans over 64 yard layouts of the realistic simulator:
#   forksense sim generate --out data/sim_yards --sequences 80 --frames 16 --seed 51
# runs 0-63 (sequences 0-127) train, runs 64-79 (sequences 128-159, layouts of the test seed stream of
# seed 51) validate; 24 validation scans spread over them are scored per epoch. Final tests: seeds 101-103,
# never seen here (`forksense evaluate --data T1 T2 T3`). models/shipped/EVAL.md has every command.
name: forksense_edge
backbone: shufflenet_edge
attention: lite
num_classes: 10
height: 128
width: 2048
out_dir: runs/sim_edge_yards
device: auto
threads: 1  # under the shared 2-core load one thread trains faster than two (models/README.md)
seed: 0
data:
  root: data/sim_yards
  train_split: train
  valid_split: test
  normals: forward
  crop_width: 256
  roll: true
  flip_probability: 0.5
  focus_classes: [person, forklift, car, lane_marking, vegetation]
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
  alpha: 0.5  # persons: false positives weigh as much as misses (false persons cost the truck)
  beta: 0.5
  class_weights: auto
optim:
  lr: 0.002
  batch_size: 8
  epochs: 1000
  max_steps_per_epoch: 40  # a checkpoint and a validation every 40 steps
  plateau_patience: 5
  plateau_factor: 0.5
  autocast: none  # bf16 autocast measured 8x slower per step for this network on this CPU
  max_minutes: 45  # ends by the deadline on the shared box (the cache of 2,048 scans takes ~20 min before)
init:
  checkpoint: runs/sim_edge/best.pt
