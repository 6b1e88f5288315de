# SDR-4X-like small humanoid: better odometry than the quadruped, camera in the head.
name: sdr4x
camera:
  width_px: 320
  height_px: 240
  fx_px: 277.0        # about 60 deg horizontal field of view
  fy_px: 277.0
  cx_px: 160.0
  cy_px: 120.0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  rate_hz: 15.0
head:
  neck_xy_m: [0.0, 0.0]
  neck_height_m: 0.48
  camera_offset_m: [0.05, 0.0, 0.04]
  pan_limits_deg: [-80.0, 80.0]
  tilt_limits_deg: [-20.0, 50.0]
  angle_sigma_deg: 0.2   # reported pan/tilt error (1 sigma)
motion_noise:
  trans_per_m: 0.06
  rot_per_rad: 0.05
  rot_per_m: 0.05
  slip_per_m: 0.03
  floor_m: 0.0005
  floor_rad: 0.0005
locomotion:
  kind: humanoid
  max_speed_m_s: 0.20
  max_turn_rad_s: 0.8
  odometry_rate_hz: 50.0
