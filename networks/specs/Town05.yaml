name: Town05
description: >
  Held-out test town. Multi-lane urban grid (2 lanes each way) inside a two-way ring road
  (60 km/h), joined by radial spokes; signalised grid, stop signs at the grid corners.
seed: 5
defaults: {lanes: 2, speed_kmh: 40, sidewalk_m: 3.0, lane_width_m: 3.3}
grids:
  - {prefix: g, xs: [-180, -60, 60, 180], ys: [-150, -50, 50, 150]}
rings:
  - {prefix: r, centre: [0, 0], radii: [330, 290], points: 16, squareness: 4,
     lanes: 2, speed_kmh: 60, sidewalk_m: 2.0, lane_width_m: 3.5}
roads:
  - {path: [g3_2, r1], lanes: 1, speed_kmh: 50}
  - {path: [g3_3, r2], lanes: 1, speed_kmh: 50}
  - {path: [g2_3, r3], lanes: 1, speed_kmh: 50}
  - {path: [g1_3, r5], lanes: 1, speed_kmh: 50}
  - {path: [g0_3, r6], lanes: 1, speed_kmh: 50}
  - {path: [g0_2, r7], lanes: 1, speed_kmh: 50}
  - {path: [g0_1, r9], lanes: 1, speed_kmh: 50}
  - {path: [g0_0, r10], lanes: 1, speed_kmh: 50}
  - {path: [g1_0, r11], lanes: 1, speed_kmh: 50}
  - {path: [g2_0, r13], lanes: 1, speed_kmh: 50}
  - {path: [g3_0, r14], lanes: 1, speed_kmh: 50}
  - {path: [g3_1, r15], lanes: 1, speed_kmh: 50}
junctions:
  traffic_light: [g1_1, g1_2, g2_1, g2_2, g1_0, g2_0, g1_3, g2_3, g0_1, g0_2, g3_1, g3_2,
                  r1, r5, r9, r13]
  allway_stop: [g0_0, g3_3]
  priority_stop: [g0_3, g3_0, r2, r6, r10, r14]
