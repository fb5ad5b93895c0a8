# The paper's grid scaled to a 2-core CPU, with students that drive: the recipe of
# results/learned-agent (recovery views in half the training frames, standing frames
# thinned) over three training sets in Tab. 1's proportions (the middle one under two
# seeds), 6 validated checkpoints a run, every one driven on every validation set and on
# the whole test (Town05 long routes to their end or the Leaderboard timeout).
# Budget (estimated from bench figures on this machine, load ~1): training 4 runs x 12
# epochs, ~300K samples at ~85 samples/s = ~60 min; collection ~5 min; per checkpoint
# ~3 min of validation (routes capped at 120 simulated seconds, `max_route_s`) and ~2 min
# of test; 24 checkpoints: ~2 h. About 3 h in all: it does not fit 150 minutes, and what
# it keeps is named in the report. It resumes where it stopped (rerun the same command).
name: cpu
train_towns: [Town01, Town02, Town03, Town04, Town06, Town07, Town10]
val_towns: [Town01, Town02, Town03, Town04, Town06, Town07]
test_town: Town05
model: small
epochs: 12
validate_every: 2
batch_size: 32
train_sets: {D100K: 4090, D160K: 6545, D220K: 9000}  # frames, Tab. 1's proportions
route_kinds: [tiny, short]
routes_per_town: 30
middle: D160K
middle_seeds: [0, 1]
val_sets:
  160T: {kind: tiny, count: 12}
  80T: {subset_of: 160T, count: 6}
  22S1: {kind: short, count: 5, sim_seeds: [0, 1]}
  22S2: {kind: short, count: 5}
  11S: {subset_of: 22S1, count: 3}
  12L: {kind: long, count: 3}
  6L: {subset_of: 12L, count: 2}
test: {kind: long, count: 2, runs: 2}
vehicles: 60
pedestrians: 30
workers: 2
max_route_s: 120  # validation only; the test runs whole
shift_views: 0.5
standing_keep: 0.1
train_threads: 2
