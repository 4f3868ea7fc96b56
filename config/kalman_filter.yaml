# Kalman filter of the hydraulic states x = [g, q, q_hr, h_st] (paper, Section V),
# y = [g, h_st, h, P_m], u = [g*, omega].
/**/kalman_filter:
  ros__parameters:
    period_s: 0.02              # docs/architecture.md §3; also the ZOH discretisation step
    stale_after_periods: 10     # measurement older than 10 periods: predict only
    # 'fixed' = the paper: linearised once at the initial stationary point. After the load step
    # g falls from 0.76 to 0.26 and that model's q_hr is off by up to 0.034 (RMSE 0.013); the
    # extended filter (nonlinear prediction, re-linearised at the estimate) stays below 2e-5.
    linearisation: extended
    gain: covariance            # 'steady_state' = the paper's Riccati (DARE) gain; same accuracy here
    substeps: 2                 # RK4 substeps of the nonlinear prediction (extended)
    setpoint_delay_s: 0.01      # the plant applies a setpoint at its next tick (docs/architecture.md §4)
    # docs/architecture.md §8 values. Q is the continuous-time intensity of the paper's continuous filter
    # (Q_d = Q T): with sensor noise on, Q taken per period lets q_hr wander (RMSE 0.04 vs 0.004).
    q_diag_per_s: [1.0e-6, 1.0e-4, 1.0e-4, 1.0e-6]
    r_diag: [1.0e-6, 4.0e-6, 2.5e-5, 2.5e-5]    # per sample: sensor std 0.001, 0.002, 0.005, 0.005
    p0_diag: [1.0e-4, 1.0e-3, 1.0e-3, 1.0e-4]   # start: the stationary point, about 0.03 pu off at most
