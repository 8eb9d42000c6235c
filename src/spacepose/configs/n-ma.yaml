# Ablation N-MA: the paper's encoder and decoder on the single frame I_t (no motion awareness).
base: paper
name: n-ma
model:
  motion_aware: false  # the paper: the N-MA ablation, the single image I_t
