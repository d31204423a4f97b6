# Holding still at the origin, the sphere gets a push: 0.05 N·s sideways on the 0.2 kg
# sphere (0.25 m/s) and a smaller one along y later.
name: push
duration_s: 5.0
disturbances:
  - {t: 0.5, kind: push, impulse: [0.05, 0.0, 0.0]}
  - {t: 2.0, kind: push, impulse: [0.0, -0.03, 0.0]}
pass:
  max_sway_deg: 7.0
  residual_sway_deg: 0.1
  settle_time_s: 2.0
  position_tolerance_m: 0.01
