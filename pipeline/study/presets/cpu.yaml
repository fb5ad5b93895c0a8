# About two hours on a 2-core CPU: the paper's grid with every set scaled down ~50x.
# Budget (measured): the small learned agent drives at ~5.5x real time per core, and a
# student that stalls or crashes runs each route to its Leaderboard timeout (5-13 minutes
# simulated), so every evaluation stops after 120 simulated seconds: one checkpoint's
# validation + test then costs ~4600 simulated seconds, ~14 CPU-minutes (the cpu10 run in
# results/study-cpu10, with 4-route short sets, measured 14 for validation and ~3 for the
# test on a shared box); 12 checkpoints (4 runs x epochs 5, 10, 15) take ~170-200
# CPU-minutes, training ~25 and collection ~5: about two hours on 2 workers.
# Long routes are scored on their first part; drop max_route_s for the full routes.
name: cpu
train_towns: [Town01, Town02, Town03, Town04, Town06, Town07, Town10]
val_towns: [Town01, Town02, Town03, Town04, Town06, Town07]
test_town: Town05
model: small
epochs: 15
validate_every: 5
batch_size: 32
train_sets: {D100K: 2000, D160K: 3340, D220K: 4560}  # frames, Tab. 1's proportions / 50
route_kinds: [tiny, short]
routes_per_town: 24
middle: D160K
middle_seeds: [0, 1]
val_sets:
  160T: {kind: tiny, count: 16}
  80T: {subset_of: 160T, count: 8}
  22S1: {kind: short, count: 6, sim_seeds: [0, 1]}
  22S2: {kind: short, count: 6}
  11S: {subset_of: 22S1, count: 3}
  12L: {kind: long, count: 4}
  6L: {subset_of: 12L, count: 2}
test: {kind: long, count: 2, runs: 3}
vehicles: 60
pedestrians: 30
workers: 2
max_route_s: 120
