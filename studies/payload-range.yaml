# Payload range: the true m2 (link 2's point mass, payload included) from 0.5 to 8 kg in
# 0.5 kg steps, with the controller's initial estimate left at the paper's 2 kg and its known
# bounds at [0.5, 10] kg. Does the estimate find the payload, how fast, and what does a
# heavy payload do to tracking? Three noise realizations per mass.
#
# 15 s simulated (not 30): enough for m2 to settle over the whole range; 16 x 3 = 48 runs,
# about 1 min on 2 cores.
#
#   canarm sweep studies/payload-range.yaml      # -> sweeps/payload-range/
name: payload-range
base: paper
seed: 77
set:
  timing.duration_s: 15
grid:
  plant.m2: {start: 0.5, stop: 8, step: 0.5}
samples: 3
convergence:
  tolerance_percent: 10
  min_hold_s: 2
