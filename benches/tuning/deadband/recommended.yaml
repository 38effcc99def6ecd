# flow_docking simulate --sweep: recommended setting
# criterion: 0 collisions, 0 aborts and 0 timeouts; of those, the settings whose worst |stop error| (bumper centre along the heading − stand-off) is within 1 mm of the smallest; of those, the shortest mean time to dock
# 20 trials, seed 6: worst |stop error| 3.0 mm, mean time to dock 8.29 s (defaults: NaN mm, NaN s, 20 failures)
flow_docking:
  ros__parameters:
    min_drive_speed: 0.12
