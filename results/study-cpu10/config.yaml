# The cpu scale (pipeline/study_presets/cpu.yaml) cut to fit one working session beside
# issue 6's training: 10 epochs (validated at 5 and 10), short validation sets of 4
# routes, and every evaluation stopped after 120 simulated seconds (a student that crashes
# or stalls otherwise runs each route to its Leaderboard timeout, 5-13 minutes simulated),
# so long routes are scored on their first part. Run with
#   python -m pipeline study --scale cpu --config results/study-cpu10/config.yaml --out runs/study-cpu10
name: cpu10
epochs: 10
val_sets:
  160T: {kind: tiny, count: 16}
  80T: {subset_of: 160T, count: 8}
  22S1: {kind: short, count: 4, sim_seeds: [0, 1]}
  22S2: {kind: short, count: 4}
  11S: {subset_of: 22S1, count: 2}
  12L: {kind: long, count: 4}
  6L: {subset_of: 12L, count: 2}
max_route_s: 120
