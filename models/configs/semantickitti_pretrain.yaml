# Pre-training on SemanticKITTI (the paper: 50 epochs), mapped to the forksense classes by
# forksense/lidar/label_maps/semantickitti.yaml. The HDL-64E clouds are unordered: the reader
# projects them to 64 x 2048 images (RangeNet++ field of view). Needs the dataset at data/semantickitti
# (not on this machine) and a GPU to finish in reasonable time.
name: kitti_pretrain
backbone: efficientnet_s
attention: normalised
num_classes: 10
height: 64
width: 2048
out_dir: runs/kitti_pretrain
device: auto
threads: 2
data:
  root: data/semantickitti
  train_split: train
  valid_split: valid
  crop_width: 512
  focus_classes: [person, car]
  focus_probability: 0.3
  valid_max_frames: 200
loss:
  class_weights: auto
optim:
  batch_size: 8
  epochs: 50
