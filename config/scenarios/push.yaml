# Holding still at the origin, the sphere gets a push: 0.05 N·s sideways on the 0.2 kg
# sphere (0.25 m/s) and a smaller one along y later. On config/default.yaml (the pivot
# encoder, its sway weighed 3200) the pole is caught and back within 1 cm and 0.1° 2.6 s
# after the second push (1.7 s with the stiffer position weight 1000, which raises the
# single move's residual from 0.043° to 0.068°); the run goes on past that for the
# residual.
name: push
duration_s: 6.5
disturbances:
  - {t: 0.5, kind: push, impulse: [0.05, 0.0, 0.0]}
  - {t: 2.0, kind: push, impulse: [0.0, -0.03, 0.0]}
pass:
  max_sway_deg: 7.0
  residual_sway_deg: 0.1
  settle_time_s: 3.0
  position_tolerance_m: 0.01
