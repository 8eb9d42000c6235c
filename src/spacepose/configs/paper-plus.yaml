# The paper's model with the changes to decoding and pose that measured better on spacepose's own
# models (benchmarks/paper_vs_plus.py; benchmarks/results/evaluation.md, "paper vs paper-plus"),
# spacepose's checks around PnP, and the crop jitter spacepose trained with. The network is the
# paper's (`paper`), so a `paper` checkpoint can be evaluated with this preset's eval keys too;
# training differs from `paper` in the crop jitter and the cosine floor only.
base: paper
name: paper-plus
data:
  # DARK sub-pixel decoding (Zhang et al. 2020; ViTPose's own test-time option): a heatmap px is 4
  # crop px, so argmax quantises every keypoint to that grid. Measured: PCK@5 94.7 -> 98.9 and mean
  # E_q 4.03 -> 2.38 deg (zoo model), 84.0 -> 91.9 and 7.22 -> 5.45 deg (a demo N-MA model).
  heatmap: {decode: dark}
  # The crop jitter spacepose's models were trained with: uniform in ViTPose's ranges on every
  # crop, plus mmpose's optional centre shift (0.16). Not measured against the paper preset's
  # mmpose law (clipped normals, 60 % of crops rotated); kept until a run says otherwise.
  augment:
    jitter_law: uniform  # spacepose's choice: uniform in [1 - s, 1 + s], [-f, f]^2, [-r, r] deg
    scale: 0.5  # ViTPose: scale_factor 0.5, here the bound of a uniform draw
    rotation_deg: 40.0  # ViTPose: rot_factor 40, here the bound of a uniform draw
    rotation_prob: 1.0  # spacepose's choice: every crop rotated
    shift: 0.16  # mmpose: TopDownRandomShiftBboxCenter shift_factor 0.16
train:
  min_lr_ratio: 0.01  # spacepose's choice: a cosine floor, so the last epochs still learn (the cpu preset's; not measured here)
eval:
  # Keypoint errors scale with the crop, so the inlier threshold does too: a fixed 5 px failed 64 %
  # of 1280x720 validation frames (training.md, "memorisation, run-to-run noise, and the PnP
  # threshold"); on 256x192 frames it is within +-0.15 deg of OpenCV's 8 px.
  ransac_reprojection_px: 5.0
  ransac_reprojection_crop: 0.05
  # SQPnP (a globally optimal solver) inside RANSAC: E_t 0.178 -> 0.173 m and 0.389 -> 0.354 m on
  # the two models above, E_q equal or better.
  pnp_solver: sqpnp
  ransac_iterations: 200
  ransac_confidence: 0.999
  # spacepose's checks around RANSAC: the inliers recounted under the final pose (>= 4), poses
  # with t_z <= 0 or an inlier behind the camera rejected, negative-peak keypoints dropped
  # (min_confidence 0). A rejected frame is a counted failure, never a silently wrong pose.
  pnp_checks: spacepose
  # Not taken over from the cpu preset: dropping keypoints under a 0.1 peak changed nothing on
  # either model, and LM refinement after RANSAC made E_t worse on both (0.173 -> 0.178 m,
  # 0.354 -> 0.377 m), so both stay at the paper's (every keypoint, no refinement).
