# The largest study that fitted the last hour of a 2-core working session: the cpu scale
# (pipeline/study_presets/cpu.yaml) with every set shrunk further. Run with
#   python -m pipeline study --scale cpu --config results/study-mini/config.yaml --out runs/study-mini
name: mini
epochs: 6
validate_every: 2
train_sets: {D100K: 400, D160K: 670, D220K: 910}  # frames: Tab. 1's proportions / 250
routes_per_town: 6
val_sets:
  160T: {kind: tiny, count: 6}
  80T: {subset_of: 160T, count: 3}
  22S1: {kind: short, count: 2, sim_seeds: [0, 1]}
  22S2: {kind: short, count: 2}
  11S: {subset_of: 22S1, count: 1}
  12L: {kind: long, count: 2}
  6L: {subset_of: 12L, count: 1}
test: {kind: long, count: 1, runs: 3}
vehicles: 60
pedestrians: 20
max_route_s: 90  # every evaluation stops after 90 simulated seconds (CPU budget): long routes are cut short
