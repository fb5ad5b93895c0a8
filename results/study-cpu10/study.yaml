name: cpu10
train_towns:
- Town01
- Town02
- Town03
- Town04
- Town06
- Town07
- Town10
val_towns:
- Town01
- Town02
- Town03
- Town04
- Town06
- Town07
test_town: Town05
model: small
epochs: 10
validate_every: 5
batch_size: 32
train_sets:
  D100K: 2000
  D160K: 3340
  D220K: 4560
route_kinds:
- tiny
- short
routes_per_town: 24
middle: D160K
middle_seeds:
- 0
- 1
val_sets:
  160T:
    kind: tiny
    count: 16
    subset_of: null
    sim_seeds:
    - 0
  80T:
    kind: tiny
    count: 8
    subset_of: 160T
    sim_seeds:
    - 0
  22S1:
    kind: short
    count: 4
    subset_of: null
    sim_seeds:
    - 0
    - 1
  22S2:
    kind: short
    count: 4
    subset_of: null
    sim_seeds:
    - 0
  11S:
    kind: short
    count: 2
    subset_of: 22S1
    sim_seeds:
    - 0
  12L:
    kind: long
    count: 4
    subset_of: null
    sim_seeds:
    - 0
  6L:
    kind: long
    count: 2
    subset_of: 12L
    sim_seeds:
    - 0
test:
  kind: long
  count: 2
  runs: 3
vehicles: 60
pedestrians: 30
workers: 2
seed: 0
max_route_s: 120
