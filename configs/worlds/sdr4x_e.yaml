name: sdr4x-e
robot: sdr4x
description: "SDR-4X-like world map e: six unique landmarks on the walls of a 4 x 3 m room; paper experiment 2"
bounds_m: [-2.0, -1.5, 2.0, 1.5]
start_pose: {x_m: 0, y_m: 0, theta_deg: 0}
landmarks:
  - {id: RGB, x_m: 2.0, y_m: 0.7, facing_deg: 180, height_m: 0.3}
  - {id: GBY, x_m: 0.9, y_m: 1.5, facing_deg: -90, height_m: 0.3}
  - {id: BYR, x_m: -0.8, y_m: 1.5, facing_deg: -90, height_m: 0.3}
  - {id: YRG, x_m: -2.0, y_m: 0.6, facing_deg: 0, height_m: 0.3}
  - {id: MCR, x_m: -2.0, y_m: -0.9, facing_deg: 0, height_m: 0.3}
  - {id: CMB, x_m: -0.5, y_m: -1.5, facing_deg: 90, height_m: 0.3}
waypoints_m:
  - [1.2, 0.7]
  - [-1.2, 0.7]
  - [-1.2, -0.7]
  - [1.2, -0.7]
  - [0.0, 0.0]
