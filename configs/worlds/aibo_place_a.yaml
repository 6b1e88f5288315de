name: aibo-place-a
robot: aibo
description: "AIBO-like place A: the same four unique landmarks as the other two places, arranged differently (paper experiment 1)"
bounds_m: [-1.2, -0.9, 1.2, 0.9]
start_pose: {x_m: 0, y_m: 0, theta_deg: 0}
landmarks:
  - {id: RGB, x_m: 1.2, y_m: 0.3, facing_deg: 180, height_m: 0.1}
  - {id: GYR, x_m: 0.2, y_m: 0.9, facing_deg: -90, height_m: 0.1}
  - {id: BRY, x_m: -1.2, y_m: -0.2, facing_deg: 0, height_m: 0.1}
  - {id: YBG, x_m: -0.4, y_m: -0.9, facing_deg: 90, height_m: 0.1}
waypoints_m:
  - [0.5, 0.3]
  - [-0.5, 0.3]
  - [-0.5, -0.3]
  - [0.5, -0.3]
  - [0.0, 0.0]
