# The default: a small ViT and OpenCV DIS flow, sized to learn on a 2-core CPU in minutes.
name: cpu
num_keypoints: 8
data:
  gap: 7
  input_size: [128, 128]
  workers: 2
model:
  motion_aware: true
  encoder: {embed_dim: 192, depth: 4, num_heads: 3, patch_size: 16, drop_path: 0.0, weights: null}
  flow: {model: dis, weights: null}
  fusion: {blocks: 1, num_heads: 3}
  head: {deconv_channels: 64, fusion_channels: 32}
train:
  epochs: 30
  batch_size: 32
  lr: 1.0e-3
  warmup_steps: 50
  amp: none
  threads: 2
