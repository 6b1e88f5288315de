# An emulator run over a poor link with a flaky camera (see configs/README.md, "Emulator").
# Every key is optional; flags of `envid emulator` override single values.
seed: 7
mode: frames
exploration: landmarks
link_faults:
  byte_loss_pct: 0.5
  corrupt_pct: 0.1
  latency_ms: 20
  jitter_ms: 10
  outages_s: [[30, 33]]
frame_faults:
  drop_pct: 5
  corrupt_pct: 2
render:
  noise_sigma: 3.0
  blur_sigma_px: 0.6
odometry_faults:
  noise_scale: 2.0
  heading_drift_deg_s_per_sqrt_min: 0.5
  slips_per_min: 2
