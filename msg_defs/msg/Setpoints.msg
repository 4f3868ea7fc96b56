# Setpoints from the turbine/plant controller.
std_msgs/Header header
float64 p_g_ref  # VSG power reference P_g*, per unit
float64 g_ref    # guide vane opening reference g*, per unit
string source    # "mpc" | "pid" | "fallback" | "fixed"
