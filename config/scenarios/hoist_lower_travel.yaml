# The hoisting crane (config/crane_hoist.yaml): lower while travelling. The load, at rest
# on 2 m of rope, goes 1.2 m back along x and 0.4 m along y while it is lowered by 0.8 m,
# ending on 2.8 m of rope (the sway's period from 2.8 s to 3.4 s). Its plain Ruckig move
# takes 3.65 s.
name: hoist_lower_travel
duration_s: 8.0
config: ../crane_hoist.yaml
targets:
  - {t: 0.5, position: [-1.2, 0.4, -0.8]}
pass:
  max_sway_deg: 10.0
  residual_sway_deg: 0.1
  settle_time_s: 4.4
  position_tolerance_m: 0.01
