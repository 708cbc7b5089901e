# Weizmann "jump": jumping forward on both feet.
# Ranges found from the motion (rows at 120 fps): each forward jump of subject 16 with the 1-s window
# where the feet leave the ground (both feet more than 5 cm above their 5th-percentile height) and
# half a second either side.
# Held out for evaluation: 16_10 (another take) and 02_04 (another subject).
name: jump
description: Forward jumps on both feet (CMU 16_05, 16_06, 16_07, 16_09).
seed: 0
data:
  trials: ["16_05[30:292]", "16_06[147:404]", "16_07[133:408]", "16_09[194:459]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/actions/jump
