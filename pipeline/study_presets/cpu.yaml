# About two hours on a 2-core CPU: the paper's grid with every set scaled down ~100x.
name: cpu
train_towns: [Town01, Town02, Town03, Town04, Town06, Town07, Town10]
val_towns: [Town01, Town02, Town03, Town04, Town06, Town07]
test_town: Town05
model: small
epochs: 20
validate_every: 5
batch_size: 32
train_sets: {D100K: 1000, D160K: 1670, D220K: 2280}  # frames, Tab. 1's proportions / 100
route_kinds: [tiny, short]
routes_per_town: 12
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
test: {kind: long, count: 4, runs: 3}
vehicles: 60
pedestrians: 30
workers: 2
