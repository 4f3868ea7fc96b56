description: Paper case 1 with the PID governor instead of the MPC (VSG 1 % droop); Bus 7 load -160 MW at 0 s, +160 MW at 60 s.
duration_s: 120.0
controller: pid
parameters:
  vsg.droop: 0.01
events:
  - {t_s: 0.0, kind: load_step, target: bus7, value_mw: -160.0, fraction: 0.0}
  - {t_s: 60.0, kind: load_step, target: bus7, value_mw: 160.0, fraction: 0.0}
