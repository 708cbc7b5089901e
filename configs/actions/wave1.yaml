# Weizmann "wave1": waving one hand over the head.
# Ranges found from the motion (rows at 120 fps; subject 14's "direct traffic, wave, point" takes):
# the right wrist above its shoulder (+0.28–0.31 m) while the left wrist is more than 0.2 m below
# its own, with at least two reversals of the forearm's side-to-side swing (5 cm hysteresis; a
# swing of 0.24–0.25 m). Every one-hand wave in the data is of the right hand: the model learns
# each clip and its left/right mirror (model.mirror), so that either hand is a wave.
# Held out for evaluation: 14_25[1807:1957].
name: wave1
description: Waving one hand (CMU 14_26, 14_24; either hand, by the mirror).
seed: 0
data:
  trials: ["14_26[925:1159]", "14_24[1370:1566]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
  mirror: true
output:
  dir: runs/actions/wave1
