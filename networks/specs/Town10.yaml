name: Town10
description: >
  Compact downtown: short signalised blocks of two-lane-each-way streets and tall buildings.
seed: 10
defaults: {lanes: 2, speed_kmh: 40, sidewalk_m: 3.5, lane_width_m: 3.2}
grids:
  - {prefix: g, xs: [-240, -144, -48, 48, 144, 240], ys: [-192, -96, 0, 96, 192]}
junctions:
  traffic_light: [g1_1, g2_1, g3_1, g4_1, g1_2, g2_2, g3_2, g4_2, g1_3, g2_3, g3_3, g4_3,
                  g0_2, g5_2, g2_0, g3_4]
  allway_stop: [g0_0, g5_4]
  priority_stop: [g5_0, g0_4]
furniture: {building_height_m: [20, 70], building_depth_m: [12, 22], frontage_m: [16, 34],
            setback_m: 4.5, parked_cars_per_km: 8}
