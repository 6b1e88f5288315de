# envid agent parameters. Every key is optional; the values below are the defaults.
identify:
  method: mahalanobis        # closed-form (the paper's eq. 6-7) or mahalanobis (true eq. 1-3, refined)
  n_min: 2                   # associated landmarks needed to match a stored map at all (paper: 2)
  min_landmarks: 3           # associated landmarks needed for a decision (the paper advises 3)
  max_score: null            # optional ceiling on W of eq. 1 (mean squared Mahalanobis distance); null: none
  min_ratio: 1.0             # optional: second-best W at least this many times the best W; 1: no such guard
  closed_form_sigma_m: 0.1   # sigma of the isotropic model (eq. 5) that scales the closed-form W
  model_sigma_m: 0.05        # unmodelled landmark error: sigma^2 I added to every combined covariance
  outlier_chi2: 13.8         # a pair with d^2 above this (chi2(2) at 0.999) is left out of the alignment
  max_outlier_fraction: 0.25 # at most this share of a map's pairs is left out
  outlier_min_inliers: 3     # ...keeping at least this many (three fix an alignment)
  exact_below: 8             # up to this many candidates, every candidate's W is fully refined
  ranking_size: 16           # how many of the best candidate maps an estimate lists
  # The visit model of the decision (agent/method/evidence.py).
  change_probability: 0.05   # epsilon: prior that a landmark of a stored room has changed since
  miss_probability: 0.1      # a landmark in the camera's view is never detected in a whole visit
  view_range_m: 1.5          # the camera's reach until 10 sightings (then estimated from them)
  area_margin_m: 1.0         # a changed landmark lies in the stored map's bounding box grown by this
  new_place_prior: 0.5       # prior that the place is not in the database
  # `envid calibrate` fits these four per database and stores them there; the agent uses the
  # stored values. Set one here to override the database (the override is reported in status).
  # twin_difference: 0.3     # delta: share of landmarks in which a room laid out alike differs
  # twin_prior: 0.1          # rho: a new place is a twin of a stored room, relative to unlike any
  # temperature: 1.0         # tempering of the log-likelihood ratios (landmarks are not independent)
  # accept_posterior: 0.95   # answer `identified` when the best map's posterior is at least this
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
  max_odometry_gap_s: 0.5    # longest step taken from one sample; a longer one needs the next samples
  new_clock_samples: 3       # agreeing samples that confirm a reboot or jump (a new map session)
  finished_confirmations: 2  # consecutive "finished" exploration statuses needed ...
  finished_hold_s: 2.0       # ... standing this long (more than the robot's 1 s status period) ...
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
  learn_retry_s: 30.0        # after a failed store of a learned map, wait this long before trying again
  opencv_threads: 1          # OpenCV's threads for a frame's pixel work (1: the loop's own; 0: OpenCV's choice, every core)
console:                     # read at start only: `set` refuses these keys
  token: null                # when set, `auth TOKEN` must precede state-changing console commands (never shown)
  max_clients: 4             # TCP console clients served at once; one more is told so and closed
  idle_timeout_s: 300.0      # a client sending no command this long is closed (pty/serial: its session ends)
  auth_free_tries: 3         # failed `auth` tries per connection before the back-off (all connections: x max_clients)
  auth_lockout_s: 1.0        # the first back-off; doubles with every further failed try
  auth_lockout_max_s: 60.0   # the longest back-off
  map_folder: null           # the folder `save-map FILE` writes into (null: save-map is off)
limits:                      # bounds of every map read from outside (files, database); see configs/README.md
  max_extent_m: 10000.0      # largest |x|, |y| of a landmark position, metres
  min_variance_m2: 1.0e-12   # smallest variance of a position covariance along any direction
  max_variance_m2: 1.0e+8    # largest variance along any direction (sigma = max_extent_m)
  max_map_file_bytes: 4194304  # a longer map file is refused before parsing (4 MiB)
  max_landmarks_per_map: 10000 # most landmarks in one map file or stored map
