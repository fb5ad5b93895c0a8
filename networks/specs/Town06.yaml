name: Town06
description: >
  Long elongated highway loop (four lanes each way, 100 km/h) with ramps into a strip of
  signalised streets between its long sides.
seed: 6
defaults: {lanes: 2, speed_kmh: 40, sidewalk_m: 2.5, lane_width_m: 3.4}
grids:
  - {prefix: g, xs: [-600, -400, -200, 0, 200, 400, 600], ys: [-120, 0, 120], lanes: 1}
rings:
  - {prefix: h, centre: [0, 0], radii: [1100, 360], points: 16, squareness: 6,
     lanes: 4, speed_kmh: 100, sidewalk_m: 0, lane_width_m: 3.6}
roads:
  - {path: [h0, g6_2], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g6_0, h15], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [h8, g0_0], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g0_2, h7], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [h4, g2_2], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g4_2, h3], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [h12, g4_0], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
  - {path: [g2_0, h11], oneway: true, lanes: 1, speed_kmh: 60, sidewalk_m: 0}
junctions:
  traffic_light: [g1_1, g2_1, g3_1, g4_1, g5_1, g1_0, g3_0, g5_0, g1_2, g3_2, g5_2]
  priority_stop: [g0_1]
  allway_stop: [g6_1]
furniture: {building_height_m: [6, 18], parked_cars_per_km: 10}
