# MPC controller (docs/architecture.md §9): x = [delta_f, g, q, q_hr, h_st, omega], u = [P_g*, g*],
# P_pb a measured disturbance held over the horizon. Per unit unless a key names a unit.
# P_g soft limits are plant.converter.p_min/p_max; the P_g* reference is plant.rating.p_g0.
/**/mpc_controller:
  ros__parameters:
    period_s: 0.2               # paper
    stale_after_periods: 2      # inputs older than 0.4 s: keep the shifted plan
    horizon:
      dt_s: 0.2                 # paper
      n_steps: 41               # paper: 8.2 s
      blocks: [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 3, 3, 3, 4, 4, 4]   # paper: 21 blocks
      discretisation: zoh       # or euler (the paper's eq. (dis))
    cost:                       # (1/2) w (value - ref)^2 per step; Table III
      delta_f: 0.01
      omega: 100.0              # reference omega*(measured P_g), eq. (8)
      p_g_ref: 1000.0           # reference plant.rating.p_g0
      delta_g_ref: 30.0         # per block boundary; a cost of ~1 stops jitter, 30 also damps the
                                # bang-bang reversal after the unit loss (README, MPC tuning)
      delta_p_g_ref: 0.0
    slack:                      # Table II; one slack per variable over the horizon, (1/2) S eps^2
      q_min: 0.3
      q_max: 1.3
      q_cost: 1.0e+4            # paper: 1 (then q falls to ~0.1 after the load drop); see README
      h_st_min: 0.5
      h_st_max: 1.1
      h_st_cost: 1.0e+6
      omega_min: 0.7            # case 3 (load-step-tight-omega): 0.85
      omega_max: 2.0            # case 3: 1.10
      omega_cost: 1.0e+5
      p_g_cost: 1.0e+4          # soft rows P_g in [0, 1] (hard rows wind P_g* up, docs/architecture.md §9)
    limits:                     # hard
      g_ref_min: 0.1            # Table I
      g_ref_max: 1.3
      delta_g_ref_max: 0.04     # 0.2 pu/s x 0.2 s, at every block boundary
      p_g_ref_min: 0.0
      p_g_ref_max: 1.0
    stationary:                 # linearisation point P_g,s = clip(-P_pb)
      p_g_min: 0.05
      p_g_max: 1.0
    solver:
      name: daqp                # daqp: condensed QP, active set (default); osqp: sparse QP
      time_limit_ms: 100.0      # a slower solve is late: the shifted plan is applied
      daqp:
        primal_tol: 1.0e-9
        dual_tol: 1.0e-12
        iter_limit: 1000
        warm_start: true
      osqp:
        eps_abs: 1.0e-6
        eps_rel: 1.0e-6
        max_iter: 20000
        polishing: true
        adaptive_rho: true
        scaling: 10
        warm_start: true
