# Weizmann "pjump": jumping up and down on both feet, on the spot.
# Ranges found from the motion (rows at 120 fps): the two-foot airborne phases of 49_02 and 49_03
# (both feet more than 5 cm above their 5th-percentile height for at least 0.1 s; one-foot hops,
# 49_02[939:1890] and 49_03[483:930], left out) and the single jumps of 16_01 and 118_01 (the
# 1-s windows where the feet are off the ground, with half a second either side).
# Held out for evaluation: 13_39, 118_02, 118_03 (other takes and another subject) and 49_02[1900:2085].
name: pjump
description: Jumping in place on both feet (CMU 49_02, 49_03, 16_01, 118_01).
seed: 0
data:
  trials: ["49_02[140:430]", "49_02[570:840]", "49_03[100:470]", "49_03[940:1500]", "16_01[24:280]",
           "118_01[314:572]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/actions/pjump
