# A change of who controls or protects the unit: a transfer between the MPC and the local
# governor, or a protection trip (issue 14). Sporadic: published when it happens.
std_msgs/Header header
string kind      # "to_fallback" | "to_mpc" (governor transfers) | "trip" (protection)
string reason    # "setpoints_stale" | "diagnostics_stale" | "failed_solves" | "no_mpc" | "healthy" | the relay
string detail    # one line for people
float64 value    # what decided: setpoint age (s), failed steps, healthy time (s), or omega/h_st at a trip
float64 limit    # its limit
float64 g_ref    # the applied g* at the event
float64 p_g_ref  # the applied P_g* at the event
