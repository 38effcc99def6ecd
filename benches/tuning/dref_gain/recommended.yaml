# flow_docking simulate --sweep: recommended setting
# criterion: 0 collisions, 0 aborts and 0 timeouts; of those, the settings whose worst |stop error| (bumper centre along the heading − stand-off) is within 1 mm of the smallest; of those, the shortest mean time to dock
# 10 trials, seed 5: worst |stop error| 4.3 mm, mean time to dock 8.11 s (defaults: 4.8 mm, 11.76 s, 0 failures)
flow_docking:
  ros__parameters:
    divergence_ref: 1
    gain: 0.2
