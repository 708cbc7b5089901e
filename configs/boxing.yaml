# An upper-body activity: boxing of CMU subjects 14 and 17 (the paper's third row is handshaking,
# which is not in the CMU subset beside the project). Both subjects share the 62-channel skeleton layout.
name: boxing
description: Boxing (upper-body activity), CMU 14_02 and 17_10.
seed: 0
data:
  trials: ["14_02[0:3000]", "17_10[0:3000]"]
  heldout_fraction: 0.2
model:
  state: canonical
  n_components: 5
  n_clusters: 4
  fps: 25
body:
  skeleton: "14"
output:
  dir: runs/boxing
