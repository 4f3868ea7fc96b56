# What the plant's sensors report (optionally with seeded noise). Per unit on the VSHP base.
std_msgs/Header header
float64 g        # guide vane opening
float64 h_st     # surge tank head
float64 h        # head over the turbine
float64 p_m      # turbine mechanical power
float64 omega    # turbine rotational speed
float64 p_g      # converter (grid) output power
