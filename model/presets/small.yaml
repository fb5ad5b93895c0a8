# The paper's structure narrowed to train on a 2-core CPU: channel width / 4
# (16/32/64/128), one or two blocks per stage, 128 x 128 inputs (stage maps 32/16/8/4),
# 4 x 4 anchors (32 tokens), 2 fusion layers per stage. Same heads and GRU decoder.
# No speed input: with it, the student trained on a few thousand frames copies its own
# speed (predicted speed on moving frames fell from 5.2 to 0.6 m/s when fed speed 0) and,
# once stopped at a light, never starts again.
sensors:
  camera_px: 128
  bev_px: 128
image_depth: 34
lidar_depth: 18
image_stage_layers: [2, 2, 2, 1]
lidar_stage_layers: [1, 1, 1, 1]
width: 0.25
anchors: 4
n_layer: 2
n_head: 4
mlp_ratio: 4
dropout: 0.1
head_dims: [128, 64, 64]
speed_input: false
