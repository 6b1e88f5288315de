# The robots of the UTIAS MRCLAM dataset (iRobot Create bases with a monocular camera that reads
# barcodes). Only motion_noise and locomotion are used by the dataset replay: the dataset already
# gives range and bearing, so camera and head describe a generic forward camera and are not
# measured values.
name: mrclam
camera:
  width_px: 640
  height_px: 480
  fx_px: 554.0
  fy_px: 554.0
  cx_px: 320.0
  cy_px: 240.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  rate_hz: 10.0
head:
  neck_xy_m: [0.0, 0.0]
  neck_height_m: 0.30
  camera_offset_m: [0.0, 0.0, 0.0]
  pan_limits_deg: [0.0, 0.0]
  tilt_limits_deg: [0.0, 0.0]
# Per odometry increment of 1/odometry_rate_hz (20 ms). Measured on Dataset6 against motion
# capture: the odometry's error is strongly correlated in time (about 11 % of the distance over
# 5 s windows, heading 0.055 rad per 5 s of turning, and heading drift while the log says the
# robot stands still). Independent per-increment noise must be inflated to cover that over a
# few seconds: σ over m steps grows as √m, the true error nearly as m.
motion_noise:
  trans_per_m: 1.8
  rot_per_rad: 1.5
  rot_per_m: 1.5
  slip_per_m: 0.7
  floor_m: 0.0005
  floor_rad: 0.004
locomotion:
  kind: wheeled
  max_speed_m_s: 0.3
  max_turn_rad_s: 1.0
  odometry_rate_hz: 50.0
