# `vshp study mpc-variants`: what in the MPC formulation could use its knowledge of h_st after
# the unit loss (README, Results). Each variant is a set of parameter overrides (dotted keys, as
# --set takes them) run on the study's two MPC cases (config/studies/governor-tradeoff.yaml).
variants:
  default: {}
  cost-on-g-moves-1:                       # Δg* cost 30 -> 1
    mpc_controller.cost.delta_g_ref: 1.0
  cost-on-g-moves-0.01:
    mpc_controller.cost.delta_g_ref: 0.01
  omega-cost-1000:                         # ω cost 100 -> 1000 (Table III: 100)
    mpc_controller.cost.omega: 1000.0
  step-0.1s:                               # the 0.2 s step against the PID's 20 ms: half the step
    mpc_controller.period_s: 0.1
    mpc_controller.stale_after_periods: 4
    mpc_controller.horizon.dt_s: 0.1
    mpc_controller.horizon.n_steps: 82     # the same 8.2 s horizon
    mpc_controller.horizon.blocks: [1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1,
                                    2, 2, 2, 2, 2, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 4, 4, 4, 4, 4, 4]
    mpc_controller.limits.delta_g_ref_max: 0.02   # the same 0.2 pu/s servo
