data: /work/main/runs/d8/train
out: /work/main/runs/d8/run
preset: small
val_data: /work/main/runs/d8/val
epochs: 20
batch_size: 16
seed: 0
workers: 0
threads: 2
lr: 0.0001
weight_decay: 0.01
standing_keep: 0.2
resume: false
validate_every: 5
val_routes: /work/main/runs/d8/val_routes.xml
val_seeds:
- 0
val_workers: 2
val_town: null
progress: true
model:
  name: small
  sensors:
    camera_px: 128
    bev_px: 128
  image_depth: 34
  lidar_depth: 18
  image_stage_layers:
  - 2
  - 2
  - 2
  - 1
  lidar_stage_layers:
  - 1
  - 1
  - 1
  - 1
  width: 0.25
  anchors: 4
  n_layer: 2
  n_head: 4
  mlp_ratio: 4
  dropout: 0.1
  head_dims:
  - 128
  - 64
  - 64
  lidar_channels: 2
  num_waypoints: 4
  speed_input: false
processes: 1
