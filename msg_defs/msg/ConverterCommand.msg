# VSG output to the grid converter.
std_msgs/Header header
float64 p_g_cmd  # converter power command, per unit, clipped to [0, 1]
bool saturated   # true when the VSG law asked for a value outside [0, 1]
