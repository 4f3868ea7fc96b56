description: No disturbance, fixed setpoints, no controllers (plant and grid only).
duration_s: 60.0
controller: none
