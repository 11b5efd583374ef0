# The drives' torque limit and the adaptation policies (controller.saturation): the
# paper scenario with drive.max_torque_Nm at 300 (the default: never clamped), 120, 90, 60 and
# 45 N·m, each with the three policies: through (adapt as if the computed torque were applied),
# freeze (skip the updates that measure a clamped period and the one after) and correct
# (subtract the error filter's response to M^-1 (tau computed - tau sent) from E1).
# One seed for all (the paper's, 0): the runs differ only by the limit and the policy.
#
#   canarm sweep studies/saturation-paper.yaml      # -> sweeps/saturation-paper/
#   python benchmarks/saturation_policies.py        # this study, the payload's and ur5's, one table
name: saturation-paper
base: paper
seed: 0
set:
  seed: 0
grid:
  drive.max_torque_Nm: [300, 120, 90, 60, 45]
  controller.saturation: [through, freeze, correct]
