# Weizmann "bend": bending down towards the ground and rising again.
# Ranges found from the motion (rows at 120 fps): the runs where the trunk (root → thorax) leans
# forward by more than 15° from the vertical and peaks above 45° (here 78–88°, the head from 1.60 to
# 0.75 m, the right wrist down to 0.15–0.20 m), with little sideways lean and less than 15° of hip
# turning; the five bends of 02_06 ("bend over, scoop up, rise"), each ended before the arm lift.
# Held out for evaluation: 02_06[1690:1881] (the sixth bend) and 14_20[1869:2045], [2202:2367],
# [2501:2682] (another subject's bends, straight-legged).
name: bend
description: Bending over and rising (CMU 02_06, five bends).
seed: 0
data:
  trials: ["02_06[54:233]", "02_06[363:566]", "02_06[694:888]", "02_06[1033:1199]", "02_06[1358:1535]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/actions/bend
