# TransFuser as in the paper (../shared/REFERENCE.md, Model): image ResNet-34, LiDAR
# ResNet-18 (2 BEV channels), 256 x 256 inputs, GPT fusion after each stage on 8 x 8
# anchors with 8 layers, 4 heads, MLP ratio 4, dropout 0.1; MLP 512-256-128-64; GRU 64.
sensors:
  camera_px: 256
  bev_px: 256
image_depth: 34
lidar_depth: 18
width: 1.0
anchors: 8
n_layer: 8
n_head: 4
mlp_ratio: 4
dropout: 0.1
head_dims: [256, 128, 64]
