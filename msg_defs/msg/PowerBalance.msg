# Grid power balance without the VSHP, equation (7), on the VSHP base.
std_msgs/Header header
float64 p_pb              # P_generation - P_loads - P_losses, excluding the VSHP
float64 delta_f_filtered  # delta_f through the omega_f low-pass filter
float64 rocof_filtered    # rocof through the omega_fdot low-pass filter
float64 h_grid            # grid inertia used (s, on the VSHP base)
