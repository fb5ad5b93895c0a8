# A few minutes on 2 cores: every stage of the study runs once, at toy size. CI runs it.
name: smoke
train_towns: [Town01, Town02]
val_towns: [Town01]
test_town: Town05
model: small
epochs: 2
validate_every: 1
batch_size: 16
train_sets: {D100K: 20, D160K: 33, D220K: 45}  # frames, in Tab. 1's proportions
route_kinds: [tiny, short]
routes_per_town: 2
middle: D160K
middle_seeds: [0, 1]
val_sets:
  160T: {kind: tiny, count: 2}
  80T: {subset_of: 160T, count: 1}
  22S1: {kind: short, count: 2, sim_seeds: [0, 1]}
  22S2: {kind: short, count: 2}
  11S: {subset_of: 22S1, count: 1}
  12L: {kind: long, count: 1}
  6L: {subset_of: 12L, count: 1}
test: {kind: short, count: 1, runs: 3}
vehicles: 20
pedestrians: 10
workers: 2
