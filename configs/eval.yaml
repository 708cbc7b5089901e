# The full accuracy benchmark (python -m motionbase.eval configs/eval.yaml): 72 runs per method (6 sequences × 6 headings × 2 builds); 2,649 s on 2026-12-17 with a second eval sharing the 2 cores.
name: eval
seed: 0
models:
  walking: configs/walking.yaml
  running: configs/running.yaml
sequences:
  - {trial: 16_32, model: walking, split: same-subject}
  - {trial: 16_47, model: walking, split: same-subject}
  - {trial: 07_01, model: walking, split: unseen-subject}
  - {trial: 35_01, model: walking, split: unseen-subject}
  - {trial: 16_55, model: running, split: same-subject-run}
  - {trial: "09_01", model: running, split: unseen-subject-run}
# the person walks through the scene (root motion kept) and a pinhole camera sees it, as in real
# footage; without them the synthetic walker treads on the spot under weak perspective
root_motion: true
perspective: true
# headings 0° and 180° walk straight towards and away from the camera (the hard case), 90° crosses the view
headings_deg: [0, 30, 45, 90, 150, 180]
builds:
  - {name: slim-short, height: 0.94, build: 0.85}
  - {name: heavy-tall, height: 1.06, build: 1.2}
frames: 40
particles: 200
particle_sweep: [50, 100, 200, 500]
sweep_sequences: 1
methods: [tracker, no_dynamics, full_state]
real:
  weizmann: [daria_walk, denis_walk, eli_walk, ido_walk, ira_walk, lena_walk1, lyova_walk, moshe_walk, shahar_walk,
             daria_run, denis_run, ido_run, lyova_run, shahar_run]
  weizmann_model: {walk: walking, run: running}
  casia: [nm, bg, cl]
  frames: 40
output: runs/eval
