# Kalman filter estimate of the hydraulic states x = [g, q, q_hr, h_st].
std_msgs/Header header
float64 g
float64 q
float64 q_hr
float64 h_st
float64[16] covariance  # row-major 4x4 error covariance of [g, q, q_hr, h_st]
