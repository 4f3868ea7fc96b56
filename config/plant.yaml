# Physical parameters of the plant and the grid, shared by every node (ROS 2 "/**" section),
# and the plant simulator's own settings. Per unit on the VSHP base unless a key names a unit.
# Sources: "paper" = Reigstad & Uhlen; "Kundur" = the two-area system; otherwise proposed
# (physically plausible; see README "Parameters").
/**:
  ros__parameters:
    plant:
      rating:
        s_v_mva: 350.0        # inferred from the paper's numbers
        p_g0: 0.8             # initial operating point
        f_nominal_hz: 50.0
      servo:
        t_g_s: 0.2            # eq. (1)
        g_ref_min: 0.1        # end stops of the applied g*, whatever arrives (paper, Table I)
        g_ref_max: 1.3
        rate_max_per_s: 0.2   # rate limit of the applied g*: 0.04 per 0.2 s (paper)
        rate_window_s: 0.2
      waterway:               # eq. (2)
        t_w2_s: 2.5
        c_s_s: 25.0           # Thoma: must exceed t_w2_s / (2 f_p2) = 17.9 s
        f_p1: 0.02
        f_p2: 0.07
        f_0: 0.01
      turbine:                # eq. (3); psi, xi and H_R/H_Rt are derived (README)
        t_w1_s: 1.0
        alpha_1r_deg: 10.0
        sigma: 0.2
        q_r_over_q_rt: 1.0
      generator:              # eq. (4)
        h_s: 3.5
        d: 0.0
      converter:
        t_c_s: 0.02
        p_min: 0.0            # paper, Table I
        p_max: 1.0            # paper, Table I
      optimal_speed:          # eq. (8): omega*(0.73) = 0.964, omega*(0.85) = 1.0
        knots_p_g: [0.73, 0.85]
        knots_omega: [0.964, 1.0]
        slope_below: 0.15
        slope_above: 0.6
    grid:                     # Kundur two-area system as a centre-of-inertia model
      s_sys_mva: 3600.0
      d_l: 0.0
      governor:               # transient-droop hydro governor of every other unit
        r_p: 0.08
        r_t: 0.5
        t_r_s: 8.0
        t_g_s: 0.5
        t_w_s: 2.5
      units:                  # H on each unit's own rating: sum 25.35 s on 900 MVA (paper)
        G1: {s_mva: 900.0, h_s: 6.5}
        G2: {s_mva: 900.0, h_s: 6.5}
        G3: {s_mva: 900.0, h_s: 6.175}
        G4: {s_mva: 900.0, h_s: 6.175}
      load_buses: [bus7, bus9]  # the two-area system's loads (a load_step names one of them)
    tso:                      # what the TSO tells the estimator and the MPC (paper)
      h_g_s: 25.35
      h_g_base_mva: 900.0
      d_m: 0.0
    vsg:                      # eq. (5), used by the VSG and inside the MPC model
      droop: 0.01             # 1 % (k_p = 100); the 4 % case sets 0.04
      k_d_s: 10.0

/**/plant_simulator:
  ros__parameters:
    substeps: 2               # RK4 substeps per tick (converter lag solved exactly)
    noise:                    # seeded Gaussian sensor noise, standard deviations
      enabled: false
      seed: 1
      g: 0.001
      h_st: 0.002
      h: 0.005
      p_m: 0.005
      omega: 0.0
      p_g: 0.0
    stale_after_periods: 50   # commands older than this many ticks: hold and report
    # The unit's protection relays (models/protection.py; issue 14). A relay trips on the true
    # state, instantaneously; a trip closes the guide vane and trips the converter (P_g -> 0) and
    # fails the run (exit 1) naming the relay, the time and the state. The paper gives only the
    # operating band (Table II: h_st in [0.5, 1.1], omega in [0.7, 2.0] as soft MPC limits), not
    # the relays; the values below are proposed, each outside every transient of normal operation
    # (README, Results: omega 0.856-1.166, h_st 0.81-1.1006 over the paper's cases and the baseline).
    protection:
      enabled: true
      overspeed_trip: 1.3     # the highest operating speed is omega*(P_g = 1) = 1.09 (eq. (8)); the unit
                              # loss reaches 1.166 transiently; 1.3 = 1.09 x 1.2 leaves the usual ~20 %
                              # margin of an electrical overspeed relay above the highest operating speed
      underspeed_trip: 0.7    # paper, Table II: the lowest speed the MPC may plan (omega_min 0.7); the
                              # load increase of case 1 dips to 0.856
      h_st_max_trip: 1.2      # the tank's top: 0.1 above the 1.1 operating limit (Table II), the margin a
                              # surge tank's design keeps between the highest upsurge and overflow
      h_st_min_trip: 0.3      # the tank's bottom: 0.2 below the 0.5 operating limit (Table II); below it
                              # air would be drawn into the pressure tunnel
      emergency_closing_rate_per_s: 0.2  # paper: the servo's speed, 0.04 per 0.2 s; closing faster would
                              # raise the water hammer the waterway is designed for
      record_after_trip_s: 6.0  # (g_ref_max 1.3 - g_ref_min 0.1) / 0.2 pu/s: the longest closure, kept in the data
