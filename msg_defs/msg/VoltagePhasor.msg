# Grid voltage at the point of connection, as a PMU reports it.
std_msgs/Header header
float64 magnitude  # per unit
float64 angle      # rad, relative to a frame rotating at nominal frequency
