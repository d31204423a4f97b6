# The hoisting crane (config/crane_hoist.yaml): over an obstacle. Lift the load 0.8 m
# (2 m of rope to 1.2 m), carry it 1.2 m along x once it is up, and lower it 0.8 m behind
# the obstacle: three successive targets, each sent once the move before has ended.
# The last move's plain Ruckig time is 3.0 s.
name: hoist_obstacle
duration_s: 13.0
config: ../crane_hoist.yaml
targets:
  - {t: 0.5, position: [0.0, 0.0, 0.8]}
  - {t: 4.0, position: [1.2, 0.0, 0.8]}
  - {t: 8.5, position: [1.2, 0.0, 0.0]}
pass:
  max_sway_deg: 10.0
  residual_sway_deg: 0.1
  settle_time_s: 3.6
  position_tolerance_m: 0.01
