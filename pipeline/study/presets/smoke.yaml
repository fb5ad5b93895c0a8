# A few minutes on 2 cores: every stage of the study runs at toy size (one tiny route per
# set), so CI can check that the report is complete and its numbers consistent.
name: smoke
train_towns: [Town01, Town02]
val_towns: [Town01, Town02]  # two: the offline validation collect drives a routes file of several towns
test_town: Town05
model: small
epochs: 2
validate_every: 1
batch_size: 16
train_sets: {D100K: 20, D160K: 33, D220K: 45}  # frames, in Tab. 1's proportions
route_kinds: [tiny]
routes_per_town: 3
middle: D160K
middle_seeds: [0, 1]
val_sets:
  160T: {kind: tiny, count: 2}
  80T: {subset_of: 160T, count: 1}
  22S1: {kind: tiny, count: 1, sim_seeds: [0, 1]}
  22S2: {kind: tiny, count: 1}
  11S: {subset_of: 22S1, count: 1}
  12L: {kind: tiny, count: 1}
  6L: {subset_of: 12L, count: 1}
test: {kind: tiny, count: 1, runs: 3}
vehicles: 10
pedestrians: 5
workers: 2
max_route_s: 10  # evaluations stop after 10 simulated seconds: untrained agents idle
test_max_route_s: 10
