name: Town02
description: >
  Small town of single-lane two-way streets, tighter than Town01, with T-junctions.
seed: 2
defaults: {lanes: 1, speed_kmh: 30, sidewalk_m: 2.0, lane_width_m: 3.5}
grids:
  - prefix: g
    xs: [0, 135, 270, 405]
    ys: [0, 120, 240, 360, 480]
    skip: [[1, 1, 1, 2], [2, 2, 2, 3]]
junctions:
  traffic_light: [g1_1, g2_1, g1_2, g2_2, g1_3, g2_3, g0_2, g3_2]
  priority_stop: [g0_1, g3_3]
  allway_stop: [g1_4]
furniture: {building_height_m: [5, 12], frontage_m: [10, 18], parked_cars_per_km: 25}
