description: No disturbance, MPC and VSG (1 % droop) hold the plant at P_g = 0.8.
duration_s: 60.0
controller: mpc
