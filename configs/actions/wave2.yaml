# Weizmann "wave2": waving both hands over the head.
# Ranges found from the motion (rows at 120 fps; subject 14's "direct traffic, wave, point" takes):
# both wrists above their shoulders (+0.3 m), each forearm's side-to-side swing reversing at least
# twice (5 cm hysteresis), the two swings mirror images (correlation of the left and right forearms'
# sideways positions below −0.9).
# Held out for evaluation: 14_25[2037:2199].
name: wave2
description: Waving both hands (CMU 14_26, 14_24).
seed: 0
data:
  trials: ["14_26[1209:1500]", "14_24[1576:1785]", "14_26[2974:3169]", "14_26[4364:4586]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
output:
  dir: runs/actions/wave2
