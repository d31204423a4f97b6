# A hoisting crane (model/hoist.py): a trolley running in x and y at a fixed height and a
# winch paying the rope out and in, so the load lifts and lowers while it travels. Numbers
# for a lab crane: a 10 kg trolley, a winch whose drum weighs 1 kg referred to the rope,
# a 1 kg load on 0.5 m to 3 m of rope, 2 m of it at rest at the start.
#   Sway: omega = sqrt(g/L): a period of 1.4 s on 0.5 m of rope, 3.5 s on 3 m; the
#   controller re-linearises as the rope changes (controller/plant_models.py's schedule),
#   with a 20 ms control period and 40 stages.
#   Drives in speed mode, as most crane drives run: each command is the trolley's and the
#   rope's speed setpoints (m/s), which the drives follow through their own speed loop
#   (a 20 ms lag, at most 5 m/s²; the MPC's model includes it). The controller's
#   force_min/force_max bound the setpoints then: ±1.5 m/s for the trolley, ±1 m/s for
#   the rope; the simulated drives' force saturates at ±80 N (trolley), ±40 N (winch).
#   In force mode instead (controller.drive.mode and sim.actuator.mode: force), the
#   commands are forces: ±60 N for the trolley, the winch's F_w in [-40, 20] N around the
#   -m_s g = -9.8 N that holds the load.
#   Reference: gentle, as cranes move: 0.5 m/s (0.4 m/s on the rope), 0.5 m/s², 2 m/s³.
#   These are the settings of tests/controller/test_hoist_closed_loop.py.
#
# Targets are the LOAD's position measured from where it hangs at rest at the start
# (under the trolley at x = y = 0 on plant.rope_length of rope): z = 1.2 lifts it by
# 1.2 m, to 0.8 m of rope. The controller's own settings (the workspace box) are in its
# world frame, where the trolley runs at z = 0 and the load hangs at z = -L: its z range
# [-3, -0.5] m is the winch's 3 m to 0.5 m of rope, z in [-1, 1.5] m as a target.

sensors:
  preset: perfect

plant:
  configuration: hoist
  m_t: 10.0
  m_w: 1.0
  m_s: 1.0
  length_min: 0.5
  length_max: 3.0
  rope_length: 2.0

controller:
  dt: 0.02
  horizon: 40
  weights:
    position: [300.0, 300.0, 300.0]
    sway: 1000.0
    sway_rate: 100.0
    force: 1.0e-3
    force_rate: 1.0e-2
  drive:
    mode: speed
  limits:
    force_min: [-1.5, -1.5, -1.0]
    force_max: [1.5, 1.5, 1.0]
    sway_deg: 10.0
    workspace_min: [-2.0, -2.0, -3.0]
    workspace_max: [2.0, 2.0, -0.5]
    velocity_max: [1.5, 1.5, 1.0]
  reference:
    velocity: [0.5, 0.5, 0.4]
    acceleration: [0.5, 0.5, 0.5]
    jerk: [2.0, 2.0, 2.0]

sim:
  actuator:
    mode: speed
    force_min: [-80.0, -80.0, -40.0]
    force_max: [80.0, 80.0, 40.0]

bus:
  rig: hoist
