# Running model: straight runs of CMU subject 16 (16_55 and 16_56 are kept out for evaluation).
name: running
description: Straight runs of CMU subject 16 (four trials); its dynamics from fifteen more of the subject's runs.
seed: 0
data:
  trials: [16_35, 16_36, 16_45, 16_46]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
dynamics:
  # the subject's runs that veer or turn (16_37-16_44, 16_48-16_54; not the sudden stops 16_08 and
  # 16_57), projected onto the straight runs' base space: four straight runs hold some 100 frames at
  # 25 fps, too few for the 50 coefficients of the AR(2) fit, whose noise then came out ~2.5 times
  # too small for the held-out runs (docs/benchmarks/accuracy.md, "Runs: the dynamics from more runs")
  trials: [16_37, 16_38, 16_39, 16_40, 16_41, 16_42, 16_43, 16_44, 16_48, 16_49, 16_50, 16_51, 16_52, 16_53, 16_54]
output:
  dir: runs/running
