"""Time tolerances shared by every layer.

Stamps travel as integer nanoseconds (std_msgs/Header), and the base tick is 10 ms, so two
times within TIME_TOL_S are the same instant, and a step length within STEP_TOL_S of a period
is that period (rounding of t = k * tick in floating point, never a real difference).
"""

TIME_TOL_S = 1e-9  # one nanosecond: the resolution of a header stamp
STEP_TOL_S = 1e-12  # a step length equal to the nominal period up to float rounding
REL_TOL = 1e-9  # relative slack on a limit check (a value at its limit is not a violation)
