# The demo rig: the inverted pole of the physics document (seed/pole_on_end_effector.md),
# a sphere balanced above the pivot on a force-driven cartesian end-effector.
#
# The document gives the equations but no numbers. The numbers are the defaults of the
# settings types, which describe a small robot end-effector balancing a pole:
#   plant (model/params.py): a 2 kg carriage (tool flange, gripper, moving axis parts)
#     carrying a 0.2 kg ball on a 0.5 m carbon rod, g = 9.81 m/s². The sway mode's time
#     constant is 1/sqrt(g (m_e+m_s)/(m_e l)) = 0.21 s, a classic cart-pole scale.
#   controller (controller/settings.py): 5 ms control period (about 1/40 of that time
#     constant), 40 stages (0.2 s preview), ±40 N horizontal force, u_z in [0, 60] N
#     around the 21.6 N weight, sway held below 20°.
#   sim (sim/settings.py): one step per control period, an actuator somewhat stronger
#     than the controller's limits (±60 N, u_z in [-20, 80] N), no noise or disturbance.
# Defaults live in those types; this file only says what must hold for this rig.
# `antisway config show config/default.yaml` prints every effective value and
# `antisway config keys` what each one means.

plant:
  configuration: inverted

# Sensors of a balancing robot: axis encoders (1 µm), the drives' speed, and an encoder
# at the pivot (0.05° steps) read at the control rate; no sway rate sensor
# (model/sensors.py's pivot_encoder preset).
sensors:
  preset: pivot_encoder

# The sway is read in 0.05° steps and its rate not at all (a difference of steps), so the
# hold at rest dithers by a step or two. Three weights keep that dither off the pole
# (bench/quality.py's sensing rows, python -m bench.quality; 30 cases, delays 0 and 2):
#   weights.sway 3200 (the default 100): a payload a few mm off its target is brought
#     back with a smaller lean; the residual's median 0.077° -> 0.055°;
#   weights.sway_rate 20 (the default 5): damps what the steps dither (5: 20 of 30
#     cases missed, 0.37° worst);
#   estimator.sphere_force_drift 0.001 N/√s (the default 0.003): the steady push the
#     filter reads from the steps moves the lean the MPC holds, and so the pole.
# With 20 ms of round trip nobody configured the pole peaks at 0.07–0.10° at rest on a
# quiet machine (0.12° before these three), 0.13–0.19° on a loaded one (docs/faults.md).
controller:
  weights:
    sway: 3200.0
    sway_rate: 20.0
  estimator:
    sphere_force_drift: 0.001

bus:
  rig: demo
