# ur5-payload (six joints, a 2.5 kg payload picked up at t = 10 s) with its URDF effort limits
# as they are, scaled by 0.5 (arm.effort_limit_scale: 75 N·m on the big joints, 14 N·m on the
# wrists; the trajectory needs 58 and 6.8) and by 0.25 (37.5 and 7 N·m), with each adaptation
# policy (controller.saturation); see saturation-paper.yaml.  No baseline run.
#
#   canarm sweep studies/saturation-ur5.yaml        # -> sweeps/saturation-ur5/
name: saturation-ur5
base: ur5-payload
seed: 0
set:
  seed: 0
  output.compare_baseline: false
grid:
  arm.effort_limit_scale: [1.0, 0.5, 0.25]
  controller.saturation: [through, freeze, correct]
