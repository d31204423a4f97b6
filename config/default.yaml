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

# The sway rate is not measured, so the filter's is a difference of encoder steps: a
# heavier weight on its error (20 for the default 5) damps the sway the steps dither
# (0.11° residual at rest with two untold periods, 0.06° with it; bench/quality.py's
# sensing rows, python -m bench.quality).
controller:
  weights:
    sway_rate: 20.0

bus:
  rig: demo
