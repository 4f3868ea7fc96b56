# Distributed (--backend dds) runs: faults are loud (README "Faults and isolation").
run:
  ros__parameters:
    dds_transport:          # alias: the old `dds_transport` section and its `--set dds_transport.*` keys
      sync_timeout_s: 10.0       # sync clock: longest wait for an owed input
      max_sync_timeouts: 0       # more sync timeouts than this (all nodes together) fail the run
      foreign_inputs: warn       # warn | fail when messages from outside the run were rejected,
                                 # or a second writer claimed the run on a one-producer topic
      recorder_flush_s: 0.5      # bag.mcap is flushed at least this often (SIGKILL loses at most this)
      realtime_gc: idle          # idle: GC only between steps (transport/realtime.py) | auto: Python's own
      restart:                   # realtime: a node that died is restarted (issue 14 item 3); sync: never
        enabled: true
        delay_s: 1.0             # after the death; with the start-up (~3 s) past the governor's 0.5 s
                                 # takeover, so the unit is never without a governor meanwhile
        max_restarts: 3          # per node and run; a 4th death fails the run
        # the estimators and controllers; not the plant (the unit itself) and not pid_governor: the
        # local governor is what holds the unit while another node is down, and a restarted one
        # would start from its configured g_0, not the applied g* (a bump): its death fails the run
        nodes: [pll_estimator, kalman_filter, mpc_controller, vsg_controller]
