# Weizmann "jack": jumping jacks (arms from the sides up over the head while the legs jump apart and back).
# Ranges found from the motion (rows at 120 fps; subject 14's exercise routines, three jacks each):
# from the take-off dip of the root before the first hop to the landing after the last, where both
# wrists rise above the top of the head while the ankles are more than 0.45 m apart (ankle spread
# 0.1 → 0.7 m, one jack every 1.05–1.12 s). The rest of the routines (jog in place, squats, knee
# lifts, side twists, stretches) is left out.
# Held out for evaluation: 14_20[0:430] (another take's three jacks).
name: jack
description: Jumping jacks (CMU 14_06, 14_14).
seed: 0
data:
  trials: ["14_06[62:440]", "14_14[65:445]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/actions/jack
