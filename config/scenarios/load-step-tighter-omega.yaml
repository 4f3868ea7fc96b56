description: Case 3 with omega limits 0.90-1.05 that the guide vane alone cannot hold, so the MPC moves P_g*; VSG 1 % droop, Bus 7 -160 MW at 0 s, +160 MW at 60 s.
duration_s: 120.0
controller: mpc
parameters:
  vsg.droop: 0.01
  mpc_controller.slack.omega_min: 0.90
  mpc_controller.slack.omega_max: 1.05
events:
  - {t_s: 0.0, kind: load_step, target: bus7, value_mw: -160.0, fraction: 0.0}
  - {t_s: 60.0, kind: load_step, target: bus7, value_mw: 160.0, fraction: 0.0}
