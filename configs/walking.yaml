# Walking model of the paper (Sec. 3): straight walks of CMU subject 16.
# 16_32, 16_47 and 16_58 (straight walks of the same subject) are kept out for tracking evaluation.
name: walking
description: Straight walks of CMU subject 16 (five trials); heading-canonical base space for tracking.
seed: 0
data:
  trials: [16_15, 16_16, 16_21, 16_22, 16_31]
  heldout_fraction: 0.2     # the last 20 % of each trial measures the AR(2) prediction error
model:
  state: canonical          # heading-free vector (docs/design.md §3); "raw" is the paper's 59-D vector
  n_components: 5           # the paper's p = 5
  n_clusters: 4             # the paper's c = 4 motion phases
  fps: 25                   # dynamics are learnt at the video frame rate
dynamics:
  fine_tune: false
output:
  dir: runs/walking
