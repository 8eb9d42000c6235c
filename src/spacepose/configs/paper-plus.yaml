# The paper's model and training with the changes to decoding and pose that measured better on
# spacepose's own models (benchmarks/paper_vs_plus.py; benchmarks/results/evaluation.md, "paper vs
# paper-plus"). The network and its training are the paper's (`paper`), so a `paper` checkpoint
# can be evaluated with this preset's eval keys too.
base: paper
name: paper-plus
data:
  # DARK sub-pixel decoding (Zhang et al. 2020; ViTPose's own test-time option): a heatmap px is 4
  # crop px, so argmax quantises every keypoint to that grid. Measured: PCK@5 94.7 -> 98.9 and mean
  # E_q 4.03 -> 2.38 deg (zoo model), 84.0 -> 91.9 and 7.22 -> 5.45 deg (a demo N-MA model).
  heatmap: {decode: dark}
train:
  min_lr_ratio: 0.01  # a cosine floor, so the last epochs still learn (the cpu preset's; not measured here)
eval:
  # Keypoint errors scale with the crop, so the inlier threshold does too: a fixed 5 px failed 64 %
  # of 1280x720 validation frames (training.md, "Session 4"); on 256x192 frames it is within
  # +-0.15 deg of OpenCV's 8 px.
  ransac_reprojection_px: 5.0
  ransac_reprojection_crop: 0.05
  # SQPnP (a globally optimal solver) inside RANSAC: E_t 0.178 -> 0.173 m and 0.389 -> 0.354 m on
  # the two models above, E_q equal or better.
  pnp_solver: sqpnp
  ransac_iterations: 200
  ransac_confidence: 0.999
  # Not taken over from the cpu preset: dropping keypoints under a 0.1 peak changed nothing on
  # either model, and LM refinement after RANSAC made E_t worse on both (0.173 -> 0.178 m,
  # 0.354 -> 0.377 m), so both stay at the paper's (every keypoint, no refinement).
