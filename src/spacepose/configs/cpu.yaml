# The default: a small ViT with a convolutional stem and OpenCV DIS flow, sized to learn on a
# 2-core CPU in minutes. 64x64 crops give 16x16 heatmaps at stride 4, so the deformable fusion uses
# small dilations (the paper's 3..15 span a 64x48 map). Full-circle in-plane rotation augmentation:
# a camera roll about the optical axis is a valid view of a crop-centred spacecraft, and it spreads
# a few thousand frames over far more attitudes.
name: cpu
num_keypoints: 8
data:
  gap: 7
  input_size: [64, 64]
  workers: 2
  cache: true  # decode once, augment batches in memory: ~5x the samples/s of the per-sample loader here
  augment: {rotation_deg: 180.0}
model:
  motion_aware: true
  encoder: {embed_dim: 96, depth: 4, num_heads: 3, patch_size: 8, drop_path: 0.0, weights: null, conv_stem: true}
  flow: {model: dis, weights: null}
  fusion: {blocks: 1, num_heads: 3}
  head: {num_deconv: 1, deconv_channels: 32, fusion_channels: 16, dilations: [2, 4]}
train:
  epochs: 60
  batch_size: 32
  lr: 2.0e-3  # a small ViT from scratch learns faster at 2e-3 than 1e-3 (ablations in training.md)
  warmup_steps: 50
  amp: none
  threads: 2
  val_every: 2  # validation costs ~0.1 min an epoch here; the final epoch always validates
  # From scratch, the first 60 % of the budget trains the single-frame model (an MA step costs
  # ~2.4 N-MA steps here), the motion-aware model then starts from it: 81-86 % held-out PCK@10
  # in 10 min on 4,800 1280x720 frames on a quiet machine (68-80 % when the shared VM was ~35 %
  # slower), where MA from scratch reached 63 % (training.md, "the spread is the machine's
  # speed").
  warm_start: 0.6
  warm_start_lr_ratio: 0.5
eval:
  # Average the heatmaps over the four quarter turns of each crop (the model is trained on every
  # in-plane turn): +2 to +5 points of PCK@10 and +5 to +8 of PCK@5 for 4x the network time
  # (benchmarks/results/evaluation.md).
  test_rotations: 4
infer:
  threads: 2  # the 2-core machines this preset is sized for
