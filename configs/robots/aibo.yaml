# AIBO-like quadruped: low-resolution camera in the head, poor odometry (legs slip).
name: aibo
camera:
  width_px: 176
  height_px: 144
  fx_px: 162.0        # about 57 deg horizontal field of view
  fy_px: 162.0
  cx_px: 88.0
  cy_px: 72.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  rate_hz: 25.0
head:
  neck_xy_m: [0.06, 0.0]
  neck_height_m: 0.20
  camera_offset_m: [0.06, 0.0, 0.02]
  pan_limits_deg: [-90.0, 90.0]
  tilt_limits_deg: [-30.0, 60.0]
  angle_sigma_deg: 0.2   # reported pan/tilt error (1 sigma)
motion_noise:
  trans_per_m: 0.15
  rot_per_rad: 0.10
  rot_per_m: 0.15
  slip_per_m: 0.10
  floor_m: 0.0005
  floor_rad: 0.001
locomotion:
  kind: legged
  max_speed_m_s: 0.15
  max_turn_rad_s: 0.6
  odometry_rate_hz: 50.0
