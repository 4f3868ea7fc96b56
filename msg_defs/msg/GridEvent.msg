# A disturbance as the plant simulator applies it.
std_msgs/Header header
string kind      # "load_step" | "unit_trip"
string target    # bus or unit name, e.g. "bus7", "G2"
float64 value    # MW: load added (load_step, negative = load shed) or generation lost (unit_trip)
float64 fraction # unit_trip: fraction of the unit (its inertia and governor) lost
float64 h_grid   # grid inertia on the VSHP base (s) after the event, as the TSO reports it
