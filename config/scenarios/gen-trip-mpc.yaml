description: Half of G2 (350 MW and half its inertia) lost at 0 s; MPC turbine control, VSG at 1 % droop.
duration_s: 120.0
controller: mpc
parameters:
  vsg.droop: 0.01
events:
  - {t_s: 0.0, kind: unit_trip, target: G2, value_mw: 350.0, fraction: 0.5}
