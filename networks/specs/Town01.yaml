name: Town01
description: >
  Small town of single-lane two-way streets; T-junctions where grid streets are left out.
seed: 1
defaults: {lanes: 1, speed_kmh: 30, sidewalk_m: 2.5, lane_width_m: 3.6}
grids:
  - prefix: g
    xs: [0, 150, 300, 450, 600]
    ys: [0, 130, 260, 390]
    skip: [[1, 0, 1, 1], [3, 1, 3, 2], [2, 2, 2, 3], [1, 2, 2, 2]]
junctions:
  traffic_light: [g1_1, g2_1, g3_1, g1_2, g3_2, g2_0, g2_3, g0_1, g4_2]
  priority_stop: [g1_0, g3_3, g0_2]
  allway_stop: [g4_1]
furniture: {building_height_m: [6, 14], frontage_m: [10, 20], parked_cars_per_km: 20}
