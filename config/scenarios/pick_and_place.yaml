# Pick and place in 3D: over the pick, down, over the place, down; starting from a 3° tilt.
name: pick_and_place
duration_s: 9.0
initial_tilt_deg: [0.0, 3.0]
targets:
  - {t: 0.3, position: [0.4, 0.3, 0.2]}
  - {t: 2.5, position: [0.4, 0.3, 0.0]}
  - {t: 4.0, position: [-0.3, -0.2, 0.2]}
  - {t: 6.2, position: [-0.3, -0.2, 0.0]}
pass:
  max_sway_deg: 16.0
  residual_sway_deg: 0.1
  settle_time_s: 1.0
  position_tolerance_m: 0.01
