name: Town03
description: >
  Dense urban centre: a grid of two-lane-each-way avenues around a central roundabout.
seed: 3
defaults: {lanes: 2, speed_kmh: 40, sidewalk_m: 3.0, lane_width_m: 3.3}
grids:
  - prefix: g
    xs: [-240, -120, 0, 120, 240]
    ys: [-240, -120, 0, 120, 240]
    omit: [[2, 2]]
roundabouts:
  - {id: rb, centre: [0, 0], radius: 28, arms: [g2_3, g2_1, g3_2, g1_2],
     lanes: 1, speed_kmh: 25, sidewalk_m: 2.5}
junctions:
  traffic_light: [g1_1, g1_3, g3_1, g3_3, g2_0, g2_4, g0_2, g4_2, g1_0, g3_4, g0_3, g4_1]
  allway_stop: [g0_1, g4_3]
  priority_stop: [g3_0, g1_4]
furniture: {building_height_m: [12, 45], frontage_m: [14, 30], parked_cars_per_km: 12}
