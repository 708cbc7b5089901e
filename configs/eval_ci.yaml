# Reduced accuracy benchmark used in CI (a held-out same-subject walk, one heading, one build).
name: eval-ci
seed: 0
models:
  walking: configs/walking.yaml
sequences:
  - {trial: 16_32, model: walking, split: same-subject}
# the person walks through the scene (root motion kept) and a pinhole camera sees it, as in real
# footage; without them the synthetic walker treads on the spot under weak perspective
root_motion: true
perspective: true
headings_deg: [90]
builds:
  - {name: slim-short, height: 0.94, build: 0.85}
frames: 24
particles: 100
particle_sweep: []
methods: [tracker, no_dynamics]
real:
  weizmann: [daria_walk]
  frames: 12
output: runs/eval-ci
figures: false
