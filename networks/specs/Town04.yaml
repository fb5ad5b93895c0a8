name: Town04
description: >
  Highway loop (three lanes each way, 90 km/h) around a small signalised town, joined by
  one-way exit and entry ramps on all four sides.
seed: 4
defaults: {lanes: 1, speed_kmh: 40, sidewalk_m: 2.5, lane_width_m: 3.4}
grids:
  - {prefix: g, xs: [-320, -160, 0, 160, 320], ys: [-210, -70, 70, 210]}
rings:
  - {prefix: h, centre: [0, 0], radii: [800, 550], points: 16, squareness: 4,
     lanes: 3, speed_kmh: 90, sidewalk_m: 0, lane_width_m: 3.6}
roads:
  - {path: [h0, g4_2], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g4_1, h15], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [h8, g0_1], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g0_2, h7], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [h4, g1_3], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g2_3, h3], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [h12, g3_0], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g1_0, h11], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
junctions:
  traffic_light: [g1_1, g2_1, g3_1, g1_2, g2_2, g3_2, g2_0, g2_3, g0_1, g4_2]
  priority_stop: [g0_0, g4_3]
  allway_stop: [g4_0]
furniture: {building_height_m: [6, 20], parked_cars_per_km: 15}
