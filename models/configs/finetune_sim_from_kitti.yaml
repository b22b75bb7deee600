# Fine-tuning (the paper: 30 epochs) from the SemanticKITTI pre-training on forksense data. Every
# tensor whose name and shape fit is copied from the checkpoint; a different class count gets a new
# last head layer.
name: sim_finetune
backbone: efficientnet_s
attention: normalised
out_dir: runs/sim_finetune
init:
  checkpoint: runs/kitti_pretrain/best.pt
data:
  root: data/sim_train
  valid_split: test
  crop_width: 512
  focus_classes: [person, forklift, car, lane_marking]
  focus_probability: 0.5
  valid_max_frames: 40
loss:
  class_weights: auto
optim:
  batch_size: 8
  epochs: 30
