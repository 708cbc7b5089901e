# Running model: straight runs of CMU subject 16 (16_55 and 16_56 are kept out for evaluation).
name: running
description: Straight runs of CMU subject 16 (four trials).
seed: 0
data:
  trials: [16_35, 16_36, 16_45, 16_46]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/running
