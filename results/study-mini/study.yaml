name: mini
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
epochs: 6
validate_every: 2
batch_size: 32
train_sets:
  D100K: 400
  D160K: 670
  D220K: 910
route_kinds:
- tiny
- short
routes_per_town: 6
middle: D160K
middle_seeds:
- 0
- 1
val_sets:
  160T:
    kind: tiny
    count: 6
    subset_of: null
    sim_seeds:
    - 0
  80T:
    kind: tiny
    count: 3
    subset_of: 160T
    sim_seeds:
    - 0
  22S1:
    kind: short
    count: 2
    subset_of: null
    sim_seeds:
    - 0
    - 1
  22S2:
    kind: short
    count: 2
    subset_of: null
    sim_seeds:
    - 0
  11S:
    kind: short
    count: 1
    subset_of: 22S1
    sim_seeds:
    - 0
  12L:
    kind: long
    count: 2
    subset_of: null
    sim_seeds:
    - 0
  6L:
    kind: long
    count: 1
    subset_of: 12L
    sim_seeds:
    - 0
test:
  kind: long
  count: 1
  runs: 3
vehicles: 60
pedestrians: 20
workers: 2
seed: 0
max_route_s: 90
