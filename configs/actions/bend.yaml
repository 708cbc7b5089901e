# Weizmann "bend": bending down towards the ground and rising again.
# Ranges found from the motion (rows at 120 fps): the runs where the trunk (root → thorax) leans
# forward by more than 15° from the vertical and peaks above 45°, with little sideways lean and less
# than 15° of hip turning. Both kinds of bend the CMU subset holds: the five bends of 02_06 ("bend
# over, scoop up, rise": knees bent, the trunk to 78–88°, the head from 1.60 to 0.75 m, each ended
# before the arm lift) and the straight-legged bends of subject 14's routine 14_20 (the root stays
# at 0.94–0.99 m while the trunk goes past the horizontal, to 97–124°): two single bends and a run
# of three bounces (14_20[3027:3577]).
# Held out for evaluation: 02_06[1690:1881] (the sixth scoop) and 14_20[2501:2682] (the third
# straight-legged bend).
name: bend
description: Bending over and rising, knees bent or straight (CMU 02_06, 14_20).
seed: 0
data:
  trials: ["02_06[0:233]", "02_06[363:566]", "02_06[694:888]", "02_06[1015:1199]", "02_06[1346:1535]",
           "14_20[1865:2076]", "14_20[2184:2388]", "14_20[2994:3637]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/actions/bend
