# Walks of five CMU subjects pooled (the paper notes that walks of different people give similar
# manifolds); used by the training benchmark and as a cross-subject model.
name: walking_5subjects
description: Walks of subjects 02, 05, 07, 16 and 35 pooled.
seed: 0
data:
  trials: [02_01, 05_01, 07_01, 16_15, 35_01]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
body:
  skeleton: "16"
output:
  dir: runs/walking_5subjects
