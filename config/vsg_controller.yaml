# VSG of the grid converter, eq. (5). Its gains (droop, k_d_s) are in the shared `vsg` section
# of plant.yaml, because the MPC's model uses the same law.
/**/vsg_controller:
  ros__parameters:
    period_s: 0.01              # docs/architecture.md §3
    stale_after_periods: 50     # setpoints (or frequency) older than 0.5 s: hold the last P_g* and report
