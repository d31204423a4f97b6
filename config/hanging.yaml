# A suspended load under a gantry crane: the hanging case of the same Lagrangian (the
# sphere below the pivot). Numbers for a lab-scale crane: a 10 kg trolley carrying a 5 kg
# load on a 1.0 m rope, modelled as a massless rigid pole (valid while the rope is taut,
# i.e. while it pulls: the load is never thrown upward here).
#   Sway: omega = sqrt(g (m_e+m_s)/(m_e l)) = 3.84 rad/s, a period of 1.64 s; far slower
#   than the inverted pole, so a 20 ms control period and 40 stages (0.8 s, half a sway
#   period of preview) are enough.
#   Forces: the weight (m_e+m_s) g = 147 N; the hoist only lifts, so u_z in [0, 250] N;
#   ±60 N horizontally (up to 4 m/s² on the 15 kg total, well above the reference's
#   0.5 m/s²). The simulated drives saturate later than the controller is allowed to ask
#   (±80 N, u_z in [0, 300] N), as real drives are rated above their controller limits.
#   Reference: gentle, as cranes move: 0.5 m/s, 0.5 m/s², 2 m/s³.
#   Sway kept below 10°, a common bound for crane loads near people and structures.

# Sensors: the trolley's and hoist's encoders (10 µm), the drives' speed, and a camera
# on the trolley looking down at the hook: the sway at 25 Hz, 40 ms late, 0.1° of noise,
# no sway rate (model/sensors.py's crane_camera preset). `sensors: {preset: perfect}`
# gives the whole state exactly at every period.
sensors:
  preset: crane_camera

plant:
  m_e: 10.0
  m_s: 5.0
  l: 1.0
  configuration: hanging

controller:
  dt: 0.02
  horizon: 40
  # A 15 kg crane needs ten times the sway weight of the small inverted pole for
  # the load to arrive without residual swing (tests/controller/test_closed_loop.py).
  weights:
    position: [300.0, 300.0, 300.0]
    sway: 1000.0
    sway_rate: 100.0
    force: 1.0e-3
    force_rate: 1.0e-2
  # A 5 kg load in wind is a large sphere force; the crane's gentle sway gain lets the
  # estimator follow it ten times faster than the inverted pole's, and no faster: with
  # the camera's noise a faster estimate is a noisy force (0.11° of residual sway at
  # 0.5 N/√s against 0.04° at 0.05, bench/quality.py). The state's own process noise
  # (model_std, m/s per step) six times the default's: with less, a residual swing after
  # a move under a wrong length was read as a slowly changing sphere force (the estimate
  # lagged the true sway by 0.2 s and saw a third of its rate) and damped slowly. On 3
  # moves x 5 camera plants x untold delays 0 and 2 (30 cases): missed 9 -> 8, residual
  # p90 0.25 deg -> 0.13 deg; the cost, 0.04 -> 0.05 deg at the model's length. At 1e-3:
  # 7 missed, but 0.096 deg left on the bench's move with the rope 30 % long, more
  # than the EI shaper's 0.075 (0.062 here).
  estimator:
    force_drift: 0.5
    sphere_force_drift: 0.05
    model_std: 6.0e-4
  limits:
    force_min: [-60.0, -60.0, 0.0]
    force_max: [60.0, 60.0, 250.0]
    sway_deg: 10.0
  reference:
    velocity: [0.5, 0.5, 0.5]
    acceleration: [0.5, 0.5, 0.5]
    jerk: [2.0, 2.0, 2.0]

sim:
  actuator:
    force_min: [-80.0, -80.0, 0.0]
    force_max: [80.0, 80.0, 300.0]

bus:
  rig: crane
