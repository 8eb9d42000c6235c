# The paper's model and training with spacepose's improvements to decoding and pose, each measured
# (benchmarks/results/*.md). The network and its training are the paper's (`paper`), so a
# `paper` checkpoint can be evaluated with this preset's eval keys too.
base: paper
name: paper-plus
data:
  # DARK sub-pixel decoding (Zhang et al. 2020, ViTPose's own test-time option): heatmap px are
  # 4 crop px, so argmax alone quantises every keypoint to that grid.
  heatmap: {decode: dark}
train:
  min_lr_ratio: 0.01  # a cosine floor, so the last epochs still learn
eval:
  # Keypoint errors scale with the crop, so the inlier threshold does too: a fixed 5 px rejected
  # most keypoints of close-ups and failed 64 % of 1280x720 validation frames (training.md,
  # "Session 4"); max(5 px, 5 % of the crop diagonal) fixed it.
  ransac_reprojection_px: 5.0
  ransac_reprojection_crop: 0.05
  ransac_iterations: 200
  ransac_confidence: 0.999
  pnp_solver: sqpnp  # globally optimal minimal solver, robust with few keypoints
  min_confidence: 0.1  # drop keypoints whose heatmap peak says the network did not find them
  refine: true  # Levenberg-Marquardt on the RANSAC inliers
