# A bank of activities (issue: several activities): one base space per activity, in one checkpoint.
# Each activity is trained by its own config (paths relative to this file); the bank goes to
# runs/activities/model.pt and each activity's model, report and figures to runs/activities/<name>/.
name: activities
description: Walking, running and boxing (an upper-body activity), one base space each.
activities:
  walking: walking_3subjects.yaml   # three walkers: the bank must know other people's walks
  running: running_straight.yaml   # the straight runs' dynamics (running_straight.yaml says why)
  boxing: boxing.yaml
output:
  dir: runs/activities
