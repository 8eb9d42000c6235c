# The paper's recipe (Sosa et al., section 4.1): ViT-B/16 ImageNet init fine-tuned, RAFT-Large frozen,
# g = 7, Adam lr 1.5e-4 with a cosine schedule, global batch 128, 150 epochs (4 GPUs in the paper),
# keypoints by argmax, pose by OpenCV PnP with RANSAC. Where the paper says nothing, the value
# follows the work it builds on, named beside it: ViTPose-B (its mmpose COCO 256x192 config) for
# training and augmentation, OpenCV's solvePnPRansac defaults for PnP. spacepose's own improvements
# live in the `paper-plus` preset, each with its measurement.
# Point model.encoder.weights at a timm ViT-B/16 ImageNet checkpoint (or hub:vit_base_patch16_224.augreg_in21k_ft_in1k
# when online) and model.flow.weights at torchvision's raft_large state dict (or "hub").
name: paper
num_keypoints: 8
data:
  gap: 7
  input_size: [256, 256]
  workers: 8  # capped by the cores the process may use (spacepose.resources)
  crop_margin: 1.25  # ViTPose: the person box padded by 1.25
  heatmap: {decode: argmax}  # the paper: keypoints by argmax
  augment:  # ViTPose-B's ranges; mmpose draws them from clipped normals, spacepose uniformly in them
    scale: 0.5  # ViTPose: TopDownGetRandomScaleRotation scale_factor 0.5
    rotation_deg: 40.0  # ViTPose: rot_factor 40
    shift: 0.16  # ViTPose: TopDownRandomShiftBboxCenter shift_factor 0.16
    brightness: 0.0  # ViTPose: no photometric augmentation
    contrast: 0.0  # ViTPose: no photometric augmentation
    gamma: 0.0  # ViTPose: no photometric augmentation
    noise_std: 0.0  # ViTPose: no photometric augmentation
    blur_prob: 0.0  # ViTPose: no photometric augmentation
    # No flip: a mirrored spacecraft is not a valid view of a chiral body (REFERENCE.md).
model:
  motion_aware: true
  encoder:  # the paper: ViT-B/16, ImageNet initialisation, fine-tuned
    embed_dim: 768
    depth: 12
    num_heads: 12
    patch_size: 16
    frozen: false
    drop_path: 0.3  # ViTPose-B's drop-path rate
    weights: "hub:vit_base_patch16_224.augreg_in21k_ft_in1k"
  flow: {model: raft_large, weights: hub, num_flow_updates: 12}  # the paper: RAFT-Large, frozen
  fusion: {blocks: 1, num_heads: 8}
train:
  epochs: 150  # the paper
  batch_size: 128  # the paper (global, over its 4 GPUs)
  lr: 1.5e-4  # the paper: Adam, cosine schedule
  weight_decay: 0.0  # Adam, as the paper states (ViTPose's AdamW decay does not apply)
  min_lr_ratio: 0.0  # a plain cosine to zero
  warmup_steps: 500  # ViTPose: linear warm-up over 500 iterations
  grad_clip: 1.0  # ViTPose: gradient clipping at norm 1.0
  amp: bf16
eval:  # OpenCV's cv2.solvePnPRansac defaults; every keypoint goes in, no refinement after RANSAC
  ransac_reprojection_px: 8.0  # OpenCV: reprojectionError 8.0
  ransac_reprojection_crop: 0.0  # a fixed threshold, as OpenCV's
  ransac_iterations: 100  # OpenCV: iterationsCount 100
  ransac_confidence: 0.99  # OpenCV: confidence 0.99
  pnp_solver: iterative  # OpenCV: flags SOLVEPNP_ITERATIVE
  min_confidence: 0.0  # the paper: every argmax keypoint goes to PnP
  refine: false  # the paper: PnP with RANSAC, nothing after
