# The paper's comparison controller: PI guide vane governor on omega - omega*(P_g), P_g* held at P_g0.
pid_governor:
  ros__parameters:
    period_s: 0.02              # DESIGN.md §3
    stale_after_periods: 10     # measurement older than 10 periods: hold g*
    # Kundur's temporary-droop rule for a hydro governor (Power System Stability and Control,
    # §9.1.3): R_T = 2.3 T_W/T_M, T_R = 5 T_W with T_W = T_w1 = 1 s, T_M = 2H = 7 s gives the PI
    # K_p = 1/R_T = 3.0 and K_i = 1/(R_T T_R) = 0.6 1/s. DESIGN's K_i = 1 (T_R = 3 s) leaves the
    # governor mode at damping 0.34 at P_g = 1; 0.6 gives 0.56 there and 0.74 at P_g0.
    k_p: 3.0
    k_i_per_s: 0.6
    g_ref_min: 0.1              # paper, Table I
    g_ref_max: 1.3              # paper, Table I
    rate_max_per_s: 0.2         # paper: 0.04 per 0.2 s, the same opening and closing
