# The paper's comparison controller: PI guide vane governor on omega - omega*(P_g), P_g* held at P_g0.
/**/pid_governor:
  ros__parameters:
    period_s: 0.02              # docs/architecture.md §3
    stale_after_periods: 10     # measurement older than 10 periods: hold g*
    # The baseline, chosen as a hydropower engineer commissions a governor, without a surge tank
    # measurement in the loop: from design studies of the worst cases (`vshp study
    # governor-tradeoff`, 60 designs: K_p in {0.75 .. 12}, T_R in {2.5, 5, 10} s, rate in
    # {0.05 .. 0.2} pu/s), keep the designs whose h_st stays within the Table II limits
    # [0.5, 1.1] in both the 1 % load decrease and the unit loss, then take the fastest after the
    # unit loss (shortest time for g to rise half-way, then the highest omega min). The rule is the
    # usual one for hydro governors: gains and gate timing are set from the worst-case load
    # rejection's pressure and surge limits, not from a measurement (IEEE Std 1207-2011, guide for
    # the application of turbine governing systems for hydroelectric units; Kundur, Power System
    # Stability and Control, §9.1.3, for the temporary-droop PI form K_p = 1/R_T, K_i = K_p/T_R).
    # 6 of the 60 designs pass; this one gives h_st max 1.0979 on the load decrease, h_st min
    # 0.834 and omega min 0.9238 after the unit loss, g half-way in 1.60 s (README, Results).
    # Before: Kundur's rule R_T = 2.3 T_W/T_M, T_R = 5 T_W (K_p 3, K_i 0.6) peaks h_st at 1.1043.
    # Caveat: the rule asks nothing of damping; this design's governor mode is lightly damped
    # (0.11 at P_g = 1, small-signal). With a damping floor of 0.5 only K_p 0.75, T_R 10 s would
    # pass (README, Results).
    k_p: 6.0                    # = 1/R_T, R_T = 0.167
    k_i_per_s: 0.6              # = K_p/T_R, T_R = 10 s
    g_ref_min: 0.1              # paper, Table I
    g_ref_max: 1.3              # paper, Table I
    rate_max_per_s: 0.2         # paper: 0.04 per 0.2 s, the servo's speed, the same opening and closing
    # Beside the MPC (`controller: mpc`) this governor is the unit's local governor: it owns the
    # applied setpoint and takes control when the MPC fails (control/fallback.py; issue 14).
    fallback:
      enabled: true                    # false: the MPC passed through only; it stopping freezes g* (hold-last)
      setpoints_timeout_periods: 2.5   # x the MPC period (0.2 s) = 0.5 s: two missed MPC steps and half
                                       # a period of jitter; the MPC's own stale limit is 2 periods
      max_failed_solves: 3             # 3 steps (0.6 s) on the shifted plan: the plan's first moves are
                                       # the ones it was built for; beyond, it is an open-loop guess
      healthy_before_return_s: 5.0     # 25 MPC steps solved in a row, and longer than the governor's
                                       # closed-loop rise (g half-way in 1.6 s, README): no hand-back
                                       # in the middle of a transient the governor is handling
