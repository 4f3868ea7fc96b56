# Distributed (--backend dds) runs: faults are loud (README "Faults and isolation").
dds_transport:
  ros__parameters:
    sync_timeout_s: 10.0       # sync clock: longest wait for an owed input
    max_sync_timeouts: 0       # more sync timeouts than this (all nodes together) fail the run
    foreign_inputs: warn       # warn | fail when messages from outside the run were rejected
    recorder_flush_s: 0.5      # bag.mcap is flushed at least this often (SIGKILL loses at most this)
    realtime_gc: idle          # idle: GC only between steps (transport/realtime.py) | auto: Python's own
