# The hanging load under a gantry crane (config/hanging.yaml): pick and place, with a
# lift and a lower, at the crane's gentle reference (0.5 m/s, 0.5 m/s²).
name: crane_pick_and_place
duration_s: 18.0
config: ../hanging.yaml
targets:
  - {t: 0.5, position: [0.6, 0.0, 0.0]}
  - {t: 4.5, position: [0.6, 0.0, 0.3]}
  - {t: 7.0, position: [-0.4, 0.5, 0.3]}
  - {t: 12.0, position: [-0.4, 0.5, 0.0]}
pass:
  max_sway_deg: 5.0
  residual_sway_deg: 0.1
  settle_time_s: 2.0
  position_tolerance_m: 0.01
