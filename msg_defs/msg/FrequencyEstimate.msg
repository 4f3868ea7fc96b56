# PLL output. Sign convention: delta_f = f - f* (per unit of nominal frequency).
std_msgs/Header header
float64 delta_f  # per unit
float64 rocof    # per unit per second
