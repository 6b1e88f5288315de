# The robustness suite of `envid eval robust` (configs/README.md, "Evaluation"): the worlds of
# `suites`, each visited `seeds` times under every condition, each condition an
# `odometry_faults` section of an emulator config (configs/README.md, "Emulator"). In each the
# TRUE odometry error differs from the robot profile's model, which the agent's filter believes.
suites: [paper-aibo, paper-sdr4x]
seeds: 20
conditions:
  # the profile's model is the truth: the reference
  nominal: {}
  # the random-walk error is smaller / larger than modelled (every sigma times the scale)
  noise-0.5x: {noise_scale: 0.5}
  noise-2x: {noise_scale: 2.0}
  noise-4x: {noise_scale: 4.0}
  # errors correlated in time: a scale error of 3 % (1 sigma) drifting 2 % per sqrt(minute), a
  # heading-rate bias of 0.5 deg/s drifting 0.5 deg/s per sqrt(minute) (about 30 deg of heading
  # after a minute of walking, left alone)
  drift:
    scale_bias_sigma: 0.03
    scale_drift_per_sqrt_min: 0.02
    heading_bias_sigma_deg_s: 0.5
    heading_drift_deg_s_per_sqrt_min: 0.5
  # 4 slips per minute of walking, 1 s each: half the step lost and 10 deg/s of yaw
  slips: {slips_per_min: 4.0, slip_duration_s: 1.0, slip_loss: 0.5, slip_yaw_deg_s: 10.0}
  # all at once, at the largest noise scale
  worst:
    noise_scale: 4.0
    scale_bias_sigma: 0.03
    scale_drift_per_sqrt_min: 0.02
    heading_bias_sigma_deg_s: 0.5
    heading_drift_deg_s_per_sqrt_min: 0.5
    slips_per_min: 4.0
    slip_duration_s: 1.0
    slip_loss: 0.5
    slip_yaw_deg_s: 10.0
