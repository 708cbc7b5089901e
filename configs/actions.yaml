# A bank of Weizmann's actions, each trained on CMU motion capture alone (paths relative to this file).
# Named by Weizmann's labels. "side" (gallop sideways) and "skip" have no model: the CMU subset has
# neither (09_12's "sideways" part walks backwards and crosses over, 127_13/127_14 "side step" are
# forward runs with one lateral cut); a sequence of them is a miss.
# The bank goes to runs/actions/model.pt, each action's model and report to runs/actions/<name>/.
name: actions
description: "Weizmann's actions from CMU motion capture (bend, jack, jump, pjump, run, walk, wave1, wave2)."
activities:
  bend: actions/bend.yaml
  jack: actions/jack.yaml
  jump: actions/jump.yaml
  pjump: actions/pjump.yaml
  run: running_straight.yaml   # the straight runs' dynamics (running_straight.yaml says why)
  walk: walking_3subjects.yaml
  wave1: actions/wave1.yaml
  wave2: actions/wave2.yaml
output:
  dir: runs/actions
