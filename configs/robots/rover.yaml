# Wheeled rover: good odometry, VGA camera on a pan/tilt mast.
name: rover
camera:
  width_px: 640
  height_px: 480
  fx_px: 554.0        # about 60 deg horizontal field of view
  fy_px: 554.0
  cx_px: 320.0
  cy_px: 240.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  rate_hz: 30.0
head:
  neck_xy_m: [0.10, 0.0]
  neck_height_m: 0.35
  camera_offset_m: [0.03, 0.0, 0.03]
  pan_limits_deg: [-120.0, 120.0]
  tilt_limits_deg: [-30.0, 45.0]
  angle_sigma_deg: 0.2   # reported pan/tilt error (1 sigma)
motion_noise:
  trans_per_m: 0.03
  rot_per_rad: 0.03
  rot_per_m: 0.02
  slip_per_m: 0.0
  floor_m: 0.0002
  floor_rad: 0.0002
locomotion:
  kind: wheeled
  max_speed_m_s: 0.5
  max_turn_rad_s: 1.2
  odometry_rate_hz: 50.0
