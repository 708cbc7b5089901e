# Walking model of the bank of activities (configs/activities.yaml): subject 16's five training walks
# of configs/walking.yaml and three walks of subjects 02 and 05, so that the bank knows more than one
# walker. Subjects 07 and 35 (the eval's unseen walkers) and 16_32, 16_47, 16_58 are kept out.
name: walking_3subjects
description: Walks of subjects 16 (five), 02 (two) and 05 (one) pooled, on subject 16's body.
seed: 0
data:
  trials: [16_15, 16_16, 16_21, 16_22, 16_31, 02_01, 02_02, 05_01]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
body:
  skeleton: "16"
output:
  dir: runs/walking_3subjects
