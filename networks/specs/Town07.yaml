name: Town07
description: >
  Rural: narrow single-lane winding roads between a small village and farmsteads, stop
  signs at almost every junction, two signals in the village.
seed: 7
defaults: {lanes: 1, speed_kmh: 60, sidewalk_m: 1.5, lane_width_m: 2.9}
grids:
  - {prefix: v, xs: [-110, 0, 110], ys: [-90, 0, 90], speed_kmh: 30}
nodes:
  a0: [-520, 320]
  a1: [0, 460]
  a2: [500, 330]
  a3: [600, -180]
  a4: [120, -480]
  a5: [-470, -360]
  a6: [-620, -20]
roads:
  - {path: [a0, a1], curve_m: 40}
  - {path: [a1, a2], curve_m: -35}
  - {path: [a2, a3], curve_m: 45}
  - {path: [a3, a4], curve_m: -40}
  - {path: [a4, a5], curve_m: 30}
  - {path: [a5, a6], curve_m: -25}
  - {path: [a6, a0], curve_m: 30}
  - {path: [v1_2, a1], curve_m: 20, speed_kmh: 50}
  - {path: [v2_1, a3], curve_m: -30, speed_kmh: 50}
  - {path: [v1_0, a4], curve_m: 25, speed_kmh: 50}
  - {path: [v0_1, a6], curve_m: -20, speed_kmh: 50}
  - {path: [v2_2, a2], curve_m: 15, speed_kmh: 50}
  - {path: [v0_0, a5], curve_m: -15, speed_kmh: 50}
junctions:
  traffic_light: [v1_1, v1_2]
  priority_stop: [a1, a3, a4, a6, a2, a5, v0_1, v2_1]
  allway_stop: [v1_0, v0_0, v2_2]
furniture: {building_height_m: [4, 9], building_depth_m: [8, 14], frontage_m: [10, 18],
            building_gap_m: [20, 90], parked_cars_per_km: 6, trees_per_km: 60,
            pole_spacing_m: 50}
