# The paper's recipe (Sosa et al., section 4): ViT-Base ImageNet init fine-tuned, RAFT-Large frozen,
# g = 7, Adam lr 1.5e-4 with a cosine schedule, batch 128, 150 epochs (on 4 GPUs), keypoints by
# argmax, pose by OpenCV's PnP with RANSAC. Every value the presets know is set here, each with a
# note that starts with its source: "the paper" only where the paper's text states it; else the
# work it builds on (ViTPose-B's mmpose COCO config, DCPose, RAFT/torchvision, OpenCV, timm,
# PyTorch), or "spacepose's choice" where neither the paper nor those say (MTPose, whose recipe
# the paper follows for the fusion, heatmaps and loss, published no code or constants).
# docs/paper_preset.md lists them all; `spacepose config paper` prints them with these notes.
# spacepose's own improvements live in the `paper-plus` preset, each with its measurement.
# Weights: point model.encoder.weights at a timm ViT-B/16 ImageNet checkpoint and model.flow.weights
# at torchvision's raft_large state dict when offline (README, "Offline weights").
# Not here because they do not apply: ViTPose's flip and half-body augmentation (a mirrored
# spacecraft is not a valid view of a chiral body; it has no left/right or upper/lower keypoint
# halves) and its flip test.
name: paper  # spacepose's choice: the preset's name
num_keypoints: 8  # the paper: "eight predefined keypoints on the spacecraft structure"
data:
  gap: 7  # the paper: "frames are sampled with a seven-frame interval"
  offsets: null  # the paper: three frames I_{t-g}, I_t, I_{t+g} (null: [-gap, gap])
  edge_policy: clamp  # spacepose's choice: a window at a sequence's ends uses its nearest frames (the paper does not say)
  target_stride: 1  # spacepose's choice: every training frame is a target once per epoch
  input_size: [256, 256]  # spacepose's choice: square crops; ViTPose's 256x192 follows a standing person's box
  crop_margin: 1.25  # ViTPose: the box padded by 1.25 (mmpose's _xywh2cs padding)
  workers: 8  # spacepose's choice: loader processes, capped by the cores the process may use (spacepose.resources)
  cache: false  # spacepose's choice: the per-sample loader (decode, crop, augment each sample)
  cache_context: 2.0  # spacepose's choice: unused while data.cache is false
  cache_max_gb: 8.0  # spacepose's choice: unused while data.cache is false
  mockup_scale: multiply  # spacepose's choice: points.json metres = keypoints x mockup_scale_ratio, the public SPADES code's reading
  heatmap:
    stride: 4  # ViTPose: heatmaps at a quarter of the input (64x48 for 256x192)
    sigma: 2.0  # ViTPose: TopDownGenerateTarget sigma 2 heatmap px
    elongation: 0.15  # spacepose's choice: the motion-aware law (MTPose's formula is not public)
    sigma_max: 6.0  # spacepose's choice: the motion-aware law (MTPose's formula is not public)
    motion_threshold: 1.0  # spacepose's choice: the paper has "a fixed threshold" below which maps are circular, not its value
    neighbour_target: motion_aware  # the paper: H_{t-1}, H_{t+1} "encode the direction and magnitude of the motion of each keypoint"
    occluded_targets: draw  # spacepose's choice: no effect here, SPADES and SPARK labels flag no occlusion
    decode: argmax  # the paper: "we use argmax to extract the corresponding 2D keypoint locations"
  augment:
    enabled: true  # ViTPose: trains with its augmentation pipeline
    scale: 0.5  # ViTPose: TopDownGetRandomScaleRotation scale_factor 0.5
    shift: 0.0  # ViTPose: its COCO pipeline shifts no box centre
    rotation_deg: 40.0  # ViTPose: rot_factor 40 (a standard deviation under the mmpose law)
    jitter_law: mmpose  # ViTPose: mmpose 0.x draws, s = clip(N(1, sf), 1 - sf, 1 + sf), r = clip(N(0, rf), -2rf, 2rf)
    rotation_prob: 0.6  # ViTPose: mmpose's rot_prob default 0.6 (the other crops are not rotated)
    brightness: 0.0  # ViTPose: no photometric augmentation
    contrast: 0.0  # ViTPose: no photometric augmentation
    gamma: 0.0  # ViTPose: no photometric augmentation
    noise_std: 0.0  # ViTPose: no photometric augmentation
    blur_prob: 0.0  # ViTPose: no photometric augmentation
    blur_sigma: 1.0  # spacepose's choice: unused while blur_prob is 0
    color_cast: 0.0  # ViTPose: no photometric augmentation
    erase_prob: 0.0  # ViTPose: no photometric augmentation
    erase_max_area: 0.25  # spacepose's choice: unused while erase_prob is 0
    flare_prob: 0.0  # ViTPose: no photometric augmentation
    flare_strength: 0.8  # spacepose's choice: unused while flare_prob is 0
    vignetting: 0.0  # ViTPose: no photometric augmentation
    style_prob: 0.0  # ViTPose: no photometric augmentation
    frame_jitter: 0.0  # ViTPose: no photometric augmentation
    exposure_prob: 0.0  # ViTPose: no photometric augmentation
    exposure_stops: 2.0  # spacepose's choice: unused while exposure_prob is 0
    grayscale_prob: 0.0  # ViTPose: no photometric augmentation
    chroma_blur_prob: 0.0  # ViTPose: no photometric augmentation
    chroma_blur_sigma: 3.0  # spacepose's choice: unused while chroma_blur_prob is 0
    jpeg_prob: 0.0  # ViTPose: no photometric augmentation
    jpeg_quality_min: 30  # spacepose's choice: unused while jpeg_prob is 0
    randconv_prob: 0.0  # ViTPose: no photometric augmentation
model:
  motion_aware: true  # the paper: the motion-aware model (MA); N-MA is its single-frame ablation
  encoder:
    embed_dim: 768  # the paper: "a ViT-Base architecture as encoder" (768 wide)
    depth: 12  # the paper: "a ViT-Base architecture as encoder" (12 layers)
    num_heads: 12  # the paper: "a ViT-Base architecture as encoder" (12 heads)
    mlp_ratio: 4.0  # the paper: "a ViT-Base architecture as encoder" (MLP 3072 = 4 x 768)
    patch_size: 16  # ViTPose: ViT-B/16 (the paper names ViT-Base, not its patch size)
    drop_path: 0.3  # ViTPose: ViTPose-B's drop_path_rate 0.3
    weights: "hub:vit_base_patch16_224.augreg_in21k_ft_in1k"  # spacepose's choice: timm's AugReg ImageNet-21k->1k weights; the paper says "ImageNet weights", not which
    frozen: false  # the paper: "the encoder is fine-tuned jointly with the other components"
    conv_stem: false  # ViTPose: the plain ViT patch projection, which the ImageNet weights include
    pixel_mean: null  # timm: the weights' own normalisation (0.5 for AugReg), resolved when training starts
    pixel_std: null  # timm: the weights' own normalisation (0.5 for AugReg), resolved when training starts
  flow:
    model: raft_large  # the paper: "a pre-trained RAFT-Large model, which is kept frozen"
    weights: hub  # torchvision: Raft_Large_Weights.DEFAULT (C_T_SKHT_V2); the paper says "pre-trained", not which
    num_flow_updates: 12  # torchvision: raft_large's default number of flow updates
    scale: 0.05  # spacepose's choice: flow (crop px) x 0.05 into a 16x16 patch convolution, plus the image tokens' position embedding
  fusion:
    blocks: 1  # spacepose's choice: one cross-attention block per neighbour (MTPose's count is not public)
    num_heads: 8  # spacepose's choice: 8 heads of 96 channels (MTPose's count is not public)
    mlp_ratio: 4.0  # spacepose's choice: the FFN after the cross-attention, 4x wide as the ViT's
    shared: false  # spacepose's choice: one fusion per neighbour, as the paper draws two
  head:
    deconv_channels: 256  # ViTPose: the classic decoder's 256 channels
    num_deconv: 2  # the paper: "a decoder D, which consists of a couple of deconvolution blocks"
    dilations: [3, 6, 9, 12, 15]  # DCPose: its five dilations (the paper: "varying dilation levels")
    fusion_channels: 64  # DCPose: its 64-channel trunk (spacepose's choice: deform the two maps' mean, one kernel per keypoint, where DCPose merges by a learned convolution and deforms K->K)
loss:
  final: 1.0  # spacepose's choice: weight of the final map H_t (MTPose's weights are not public)
  prev: 0.5  # spacepose's choice: weight of H_{t-g} (MTPose's weights are not public)
  next: 0.5  # spacepose's choice: weight of H_{t+g} (MTPose's weights are not public)
train:
  epochs: 150  # the paper: "Training runs for 150 epochs"
  steps: 0  # spacepose's choice: the run's length is its epochs
  batch_size: 128  # the paper: "a batch size of 128" (global, over its 4 GPUs)
  micro_batch: 0  # spacepose's choice: the global batch split evenly over the processes
  lr: 1.5e-4  # the paper: "Adam optimiser with a learning rate of 1.5e-4"
  weight_decay: 0.0  # PyTorch: torch.optim.Adam's default (the paper names Adam; ViTPose's AdamW decay does not apply)
  warmup_steps: 500  # ViTPose: linear warm-up over 500 iterations
  min_lr_ratio: 0.0  # PyTorch: a cosine to zero, CosineAnnealingLR's eta_min 0 (the paper: "a cosine learning rate scheduler")
  grad_clip: 1.0  # ViTPose: gradient clipping at norm 1.0
  amp: bf16  # spacepose's choice: bf16 autocast on GPUs (the paper does not say)
  val_every: 1  # spacepose's choice: validate after every epoch
  best_metric: pck10  # spacepose's choice: best.pt by validation PCK@10 on the ground-truth box
  max_minutes: 0.0  # spacepose's choice: no time limit
  flow_cache: false  # spacepose's choice: the frozen flow model runs on every training crop
  init_from: null  # spacepose's choice: no checkpoint to start from; the encoder's ImageNet weights are the start
  warm_start: 0.0  # spacepose's choice: no single-frame warm start
  warm_start_lr_ratio: 0.5  # spacepose's choice: unused while train.warm_start is 0
  seed: 0  # spacepose's choice
  threads: 0  # spacepose's choice: torch's own thread count
  log_every: 10  # spacepose's choice: log every 10 steps
eval:
  batch_size: 32  # spacepose's choice: evaluation batch
  ransac_reprojection_px: 8.0  # OpenCV: solvePnPRansac reprojectionError 8.0
  ransac_reprojection_crop: 0.0  # OpenCV: a fixed threshold (no share of the crop)
  ransac_iterations: 100  # OpenCV: solvePnPRansac iterationsCount 100
  ransac_confidence: 0.99  # OpenCV: solvePnPRansac confidence 0.99
  pnp_solver: iterative  # OpenCV: solvePnPRansac flags SOLVEPNP_ITERATIVE
  min_confidence: 0.0  # OpenCV: every keypoint goes to solvePnPRansac
  refine: false  # OpenCV: solvePnPRansac's answer, nothing after it
  refine_weights: confidence  # spacepose's choice: unused while refine is false (the presets agree, so older checkpoints load)
  pnp_checks: opencv  # OpenCV: its answer kept as it is (no recount, depth or confidence check)
  test_rotations: 1  # spacepose's choice: no test-time augmentation (the paper mentions none)
  view_spread: false  # spacepose's choice: no per-view poses (a diagnostic the paper does not have)
infer:
  device: auto  # spacepose's choice: a GPU when there is one
  autocast: none  # spacepose's choice: fp32 inference, whatever train.amp trained in
  threads: 0  # spacepose's choice: torch's own thread count
