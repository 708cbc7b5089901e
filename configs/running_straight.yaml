# Running model of the banks (configs/activities.yaml, configs/actions.yaml): straight runs of CMU
# subject 16 (16_55 and 16_56 are kept out for evaluation), its dynamics from them alone. The
# tracking model, configs/running.yaml, learns its dynamics from fifteen more runs; in a bank those
# dynamics let the running model follow walks too: 18 of the 20 Weizmann walks and runs named
# right against 20 (docs/benchmarks/recognition.md, "The banks' running model").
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
  dir: runs/running_straight
