# The payload step (m2 4 -> 6 kg at t = 20 s) under the drives' torque limit, with each
# adaptation policy (controller.saturation); see saturation-paper.yaml.
#
#   canarm sweep studies/saturation-payload.yaml    # -> sweeps/saturation-payload/
name: saturation-payload
base: payload
seed: 0
set:
  seed: 0
grid:
  drive.max_torque_Nm: [300, 120, 90]
  controller.saturation: [through, freeze, correct]
