# A target changed mid-move: heading for +x, redirected to +y before arriving.
name: retarget
duration_s: 6.0
targets:
  - {t: 0.2, position: [0.6, 0.0, 0.0]}
  - {t: 0.8, position: [0.0, 0.5, 0.1]}
pass:
  max_sway_deg: 13.0
  residual_sway_deg: 0.1
  settle_time_s: 2.8
  position_tolerance_m: 0.01
