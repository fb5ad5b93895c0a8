# The paper's sizes (Tab. 1 and 2), for a GPU cluster (use --backend ray).
name: paper
train_towns: [Town01, Town02, Town03, Town04, Town06, Town07, Town10]
val_towns: [Town01, Town02, Town03, Town04, Town06, Town07]
test_town: Town05
model: paper
epochs: 50
validate_every: 5
batch_size: 64
train_sets: {D100K: 99806, D160K: 166852, D220K: 228023}
route_kinds: [tiny, short]
routes_per_town: 420
middle: D160K
middle_seeds: [0, 1]
val_sets:
  160T: {kind: tiny, count: 160}
  80T: {subset_of: 160T, count: 80}
  22S1: {kind: short, count: 22, sim_seeds: [0, 1]}
  22S2: {kind: short, count: 22}
  11S: {subset_of: 22S1, count: 11}
  12L: {kind: long, count: 12}
  6L: {subset_of: 12L, count: 6}
test: {kind: long, count: 10, runs: 3}
vehicles: null  # the Leaderboard's per-town densities
pedestrians: 60
workers: 16
