# The paper's recipe (Sosa et al.): ViT-B/16 ImageNet init fine-tuned, RAFT-Large frozen, g = 7,
# Adam lr 1.5e-4 with a cosine schedule, global batch 128, 150 epochs (4 GPUs in the paper).
# Point model.encoder.weights at a timm ViT-B/16 ImageNet checkpoint (or hub:vit_base_patch16_224.augreg_in21k_ft_in1k
# when online) and model.flow.weights at torchvision's raft_large state dict (or "hub").
name: paper
num_keypoints: 8
data:
  gap: 7
  input_size: [256, 256]
  workers: 8
model:
  motion_aware: true
  encoder: {embed_dim: 768, depth: 12, num_heads: 12, patch_size: 16, drop_path: 0.3, frozen: false,
            weights: "hub:vit_base_patch16_224.augreg_in21k_ft_in1k"}
  flow: {model: raft_large, weights: hub, num_flow_updates: 12}
  fusion: {blocks: 1, num_heads: 8}
train:
  epochs: 150
  batch_size: 128
  lr: 1.5e-4
  warmup_steps: 500
  amp: bf16
