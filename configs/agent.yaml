# envid agent parameters. Every key is optional; the values below are the defaults.
identify:
  method: mahalanobis        # closed-form (the paper's eq. 6-7) or mahalanobis (true eq. 1-3, refined)
  n_min: 2                   # associated landmarks needed to match a stored map at all (paper: 2)
  min_landmarks: 3           # associated landmarks needed for a decision (the paper advises 3)
  max_score: 6.0             # largest acceptable W of eq. 1 (mean squared Mahalanobis distance)
  min_ratio: 2.0             # second-best W must be at least this many times the best W
  closed_form_sigma_m: 0.1   # sigma of the isotropic model (eq. 5) that scales the closed-form W
  exact_below: 32            # up to this many candidates, every candidate's W is fully refined
  ranking_size: 16           # how many of the best candidate maps an estimate lists
mapping:
  relinearisations: 1        # iterated-EKF re-linearisations per observation (0 = plain EKF; the paper iterated)
  gate_probability: 0.999    # chi-square (2 dof) innovation gate; rejected observations are counted, never applied
  initial_landmarks: 16      # landmark capacity of the first covariance buffer (doubles when full)
