# Ablation FE: the full motion-aware model with the ImageNet-initialised encoder frozen.
base: paper
name: fe
model:
  encoder: {frozen: true}  # the paper: the FE ablation, the ImageNet-initialised encoder frozen
