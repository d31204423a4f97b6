# The hoisting crane (config/crane_hoist.yaml): lift while travelling. The load, at rest
# on 2 m of rope, goes 1.5 m along x and up 1.2 m together, ending on 0.8 m of rope
# (the sway's period from 2.8 s to 1.8 s). Its plain Ruckig move takes 4.25 s.
name: hoist_lift_travel
duration_s: 8.0
config: ../crane_hoist.yaml
targets:
  - {t: 0.5, position: [1.5, 0.0, 1.2]}
pass:
  max_sway_deg: 10.0
  residual_sway_deg: 0.1
  settle_time_s: 5.1
  position_tolerance_m: 0.01
