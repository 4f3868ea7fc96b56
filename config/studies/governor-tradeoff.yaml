# `vshp study governor-tradeoff`: the conventional governor's design freedom, swept.
# A design is (K_p, T_R, rate): PI gains K_p and K_i = K_p/T_R (Kundur's temporary-droop
# governor as a PI: K_p = 1/R_T, T_R the reset time) and a symmetric g* rate limit, the same
# opening and closing, as a real servo's. Every design runs the load decrease and the unit loss.
k_p: [0.75, 1.5, 3.0, 6.0, 12.0]
reset_time_s: [2.5, 5.0, 10.0]
rate_max_per_s: [0.05, 0.1, 0.15, 0.2]
coarse:                       # `--coarse` and the tests: a corner of the same grid
  k_p: [3.0, 6.0]
  reset_time_s: [10.0]
  rate_max_per_s: [0.1, 0.2]
load_scenario: load-step-1pct-pid    # (a): h_st peak over the load decrease
mpc_load_scenario: load-step-1pct
load_window_s: 59.9                  # the load decrease only: the +160 MW step comes at 60 s
trip_scenario: gen-trip-pid          # (b), (c): h_st min, omega min, g half-way time
mpc_trip_scenario: gen-trip-mpc
trip_window_s: 30.0
p_m_window_s: 5.0                    # "P_m in the first seconds": mean over [0, 5] s
first_dip_window_s: 10.0                 # the first ω dip after the unit loss: min over [0, 10] s
