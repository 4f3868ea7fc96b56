# The run as a whole (settings/run.py); the transport settings of this section are in transport.yaml.
run:
  ros__parameters:
    base_tick_s: 0.01          # base tick T_b: the plant's step; every node period is a whole number of it
                               # (alias: plant_simulator.period_s, the plant's period, which mirrors it)
