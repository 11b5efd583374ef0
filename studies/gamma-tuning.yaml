# Adaptation gain against torque noise: how fast do the estimates converge, and how well does
# the arm track, for gamma over two decades (3 ... 300, the paper's set-up uses 30) and four
# noise levels? Every point is the paper scenario (canarm run paper) with gamma (all six
# parameters) and the noise sigma set, three noise realizations (samples) each.
#
# 15 s simulated instead of the paper's 30 s: the masses settle within ~5 s at gamma = 30,
# 15 s leaves 10 s to see whether an estimate stays in its band, and a run costs ~2 s of
# wall time (9 x 4 x 3 = 108 runs: about 2 min on 2 cores).
#
#   canarm sweep studies/gamma-tuning.yaml       # -> sweeps/gamma-tuning/
name: gamma-tuning
base: paper
seed: 2024
set:
  timing.duration_s: 15
  output.tail_s: 5            # RMS servo error over the last 5 s
grid:
  controller.gamma: {start: 3, stop: 300, num: 9, log: true}   # 3, 5.3, 9.5, ..., 300
  plant.torque_noise_Nm: [0, 0.5, 1, 2]
samples: 3                    # noise realizations per grid point, each its own seed (at noise 0 they are one run)
convergence:
  tolerance_percent: 10       # band: within 10 % of the true value ...
  min_hold_s: 2               # ... to the end of the run, and entered at least 2 s before it
