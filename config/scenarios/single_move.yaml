# The default demo: one 0.5 m move along x from rest, then holding still.
# Pass bounds: the inverted pole must lean by atan(a/g) to accelerate at a, so the
# reference's 2 m/s² alone needs 11.5° of sway; the rest is margin for the feedback.
name: single_move
duration_s: 5.0
targets:
  - {t: 0.2, position: [0.5, 0.0, 0.0]}
pass:
  max_sway_deg: 13.0
  residual_sway_deg: 0.1
  settle_time_s: 1.5
  position_tolerance_m: 0.01
