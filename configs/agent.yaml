# envid agent parameters. Every key is optional; the values below are the defaults.
identify:
  method: mahalanobis        # closed-form (the paper's eq. 6-7) or mahalanobis (true eq. 1-3, refined)
  n_min: 2                   # associated landmarks needed to match a stored map at all (paper: 2)
  min_landmarks: 3           # associated landmarks needed for a decision (the paper advises 3)
  max_score: 6.0             # largest acceptable W of eq. 1 (mean squared Mahalanobis distance)
  min_ratio: 2.0             # second-best W must be at least this many times the best W
  closed_form_sigma_m: 0.1   # sigma of the isotropic model (eq. 5) that scales the closed-form W
  model_sigma_m: 0.05        # unmodelled landmark error: sigma^2 I added to every combined covariance
  outlier_chi2: 13.8         # a pair with d^2 above this (chi2(2) at 0.999) is left out and costs this much
  max_outlier_fraction: 0.25 # at most this share of a map's pairs is left out
  outlier_min_inliers: 12    # ...and only from maps that keep this many agreeing pairs
  exact_below: 8             # up to this many candidates, every candidate's W is fully refined
  ranking_size: 16           # how many of the best candidate maps an estimate lists
mapping:
  relinearisations: 1        # iterated-EKF re-linearisations per observation (0 = plain EKF; the paper iterated)
  gate_probability: 0.999    # chi-square (2 dof) innovation gate; rejected observations are counted, never applied
  initial_landmarks: 16      # landmark capacity of the first covariance buffer (doubles when full)
intake:                      # bounds on what the robot sends; a message outside them is dropped and counted
  max_range_m: 10.0          # farthest plausible landmark range
  min_range_sigma_m: 0.001   # an observation's range standard deviation must lie in [min, max]
  max_range_sigma_m: 5.0
  min_bearing_sigma_deg: 0.01 # ... and its bearing standard deviation
  max_bearing_sigma_deg: 90.0
  speed_margin: 3.0          # odometry may move this many times faster than the profile's limits
  max_time_jump_s: 30.0      # largest forward step of robot time between two odometry samples
  new_clock_samples: 3       # agreeing samples that confirm a reboot or jump (a new map session)
  finished_confirmations: 2  # consecutive "finished" exploration statuses needed ...
  min_exploration_s: 10.0    # ... after at least this much robot time of the map
admission:
  min_sightings: 3           # agreeing sightings a new landmark id needs before it enters the map
  window_s: 5.0              # ... all within this long of the first
  max_tentative: 256         # ids waiting for admission at once (outside the filter)
  max_landmarks: 128         # capacity of the map
loop:
  rate_hz: 30.0              # ticks per second of the fixed-rate loop
  identify_rate_hz: 5.0      # most identifications per second (only when the map changed)
  publish_rate_hz: 2.0       # ENV_IDENTIFICATION per second, plus one at once on every change
  hold_ms: 150.0             # filter lag behind the newest odometry, so late frames keep their time
  measurement_wait_ms: 500.0 # a measurement waits this long for odometry to cover its stamp
  robot: aibo                # robot profile (configs/robots/NAME.yaml)
console:
  token: null                # when set, `auth TOKEN` must precede state-changing console commands
