name: cpu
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
epochs: 12
validate_every: 2
batch_size: 32
train_sets:
  D100K: 4090
  D160K: 6545
  D220K: 9000
route_kinds:
- tiny
- short
routes_per_town: 30
middle: D160K
middle_seeds:
- 0
- 1
val_sets:
  160T:
    kind: tiny
    count: 12
    subset_of: null
    sim_seeds:
    - 0
  80T:
    kind: tiny
    count: 6
    subset_of: 160T
    sim_seeds:
    - 0
  22S1:
    kind: short
    count: 5
    subset_of: null
    sim_seeds:
    - 0
    - 1
  22S2:
    kind: short
    count: 5
    subset_of: null
    sim_seeds:
    - 0
  11S:
    kind: short
    count: 3
    subset_of: 22S1
    sim_seeds:
    - 0
  12L:
    kind: long
    count: 3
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
  runs: 2
vehicles: 60
pedestrians: 30
workers: 2
seed: 0
max_route_s: 120
test_max_route_s: null
shift_views: 0.5
standing_keep: 0.1
train_threads: 2
teacher: expert
teacher_config: null
