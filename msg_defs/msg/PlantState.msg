# Ground truth of the simulated plant and grid, for logging and checks. Per unit unless named.
std_msgs/Header header
float64 delta_f      # grid frequency deviation f - f*
float64 rocof        # d(delta_f)/dt, per unit per second
float64 g            # guide vane opening
float64 g_ref        # guide vane reference applied (after range clipping)
float64 q            # turbine (penstock) flow
float64 q_hr         # headrace tunnel flow
float64 h_st         # surge tank head
float64 h            # head over the turbine
float64 omega        # turbine rotational speed
float64 omega_ref    # optimal speed omega*(P_g), equation (8)
float64 p_m          # turbine mechanical power
float64 p_g          # converter output power
float64 p_g_cmd      # converter power command applied (after [0, 1] clipping)
float64 p_g_ref      # VSG power reference P_g* last received
float64 p_load       # load change plus generation lost, on the VSHP base
float64 p_units      # mechanical power change of the other units, on the VSHP base
float64 h_grid       # grid inertia constant on the VSHP base (s), after any unit loss
float64 angle        # voltage angle, rad, against the nominal frame
