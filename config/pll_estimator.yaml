# PLL (type-2 tracking loop on the voltage angle) and the power-balance estimator, eq. (7).
/**/pll_estimator:
  ros__parameters:
    period_s: 0.01              # docs/architecture.md §3
    stale_after_periods: 10     # voltage or measurement older than 10 periods: hold the estimates
    pll:                        # continuous type-2 loop, discretised by pole matching at period_s
      bandwidth_rad_s: 15.0     # natural frequency w_n (about 2.4 Hz): 20x the VSG-grid pole (~0.8 rad/s)
      damping: 1.0              # critically damped: no overshoot of the ROCOF that feeds the VSG's k_d
    power_balance:              # eq. (7); H_g,v and D_m come from the shared `tso` section
      omega_f_rad_s: 0.625      # paper
      omega_fdot_rad_s: 0.25    # paper
      h_grid_from_events: true  # the TSO updates H_g after a unit loss (paper, Section III-F)
