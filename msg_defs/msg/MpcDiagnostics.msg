# What the MPC did at one step.
std_msgs/Header header
string status            # "solved" | "fallback_failed" | "fallback_late" | "fallback_stale" | ...
string solver            # "daqp" | "osqp"
float64 solve_time_ms    # QP solve wall time
float64 step_time_ms     # whole MPC step (linearise, build, solve)
int32 iterations
float64 cost
float64 slack_q          # largest slack used on q over the horizon
float64 slack_h_st       # largest slack used on h_st
float64 slack_omega      # largest slack used on omega
float64 omega_ref        # speed reference used
uint32 failures          # failed or late solves so far
uint32 stale_inputs      # steps taken with stale inputs so far
float64[] predicted_omega
float64[] predicted_h_st
float64[] predicted_g_ref
float64[] predicted_p_g_ref
