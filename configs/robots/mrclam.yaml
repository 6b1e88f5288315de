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
# The model of agent/models/motion_model.py: variances grow with the motion (σ after 1 m of travel =
# trans_per_m, whatever the rate); the floors are per moving increment of 1/odometry_rate_hz
# (20 ms). Measured on Dataset6 against motion capture, the odometry error is strongly correlated
# in time (about 11 % of the distance over 5 s windows, 3 % over 1 s; heading 0.055 rad per 5 s
# of turning, and heading drift while the log says the robot stands still), which a random walk
# cannot follow, so the values are inflated and the heading floor (a random walk of 0.035 rad/√s
# while moving) carries most of the heading error. Chosen on the ten runs (configs/README.md).
motion_noise:
  trans_per_m: 0.06
  rot_per_rad: 0.1
  rot_per_m: 0.1
  slip_per_m: 0.05
  floor_m: 0.0005
  floor_rad: 0.005
locomotion:
  kind: wheeled
  max_speed_m_s: 0.3
  max_turn_rad_s: 1.0
  odometry_rate_hz: 50.0
