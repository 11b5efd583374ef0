# Robustness, Monte-Carlo: 240 arms drawn at random around the paper's, each with random
# initial mass estimates and a random noise level. How often, and how fast, does every
# estimate converge, and how bad does tracking get?
#
# Every draw stays inside the controller's known bounds (masses [0.5, 10] kg, friction
# [0, 5]): the method assumes the truth lies within them. The draws are the same for every
# run of the study (they derive from `seed`), and each run has its own noise seed.
#
# 10 s simulated per run (not 30): the convergence-time distribution is what this study is
# for, and 10 s covers the masses' transient; 240 runs of ~1.3 s take 3-5 min on 2 cores. Friction
# estimates are slower (see gamma-tuning): read their "not converged" counts as "not within
# 10 s", not "never".
#
#   canarm sweep studies/robustness-mc.yaml      # -> sweeps/robustness-mc/
name: robustness-mc
base: paper
seed: 1986
set:
  timing.duration_s: 10
  output.tail_s: 3
random:
  plant.m1: {distribution: uniform, low: 2, high: 8}
  plant.m2: {distribution: uniform, low: 1, high: 6}
  plant.k1: {distribution: uniform, low: 0.5, high: 3}
  plant.v1: {distribution: uniform, low: 0.5, high: 3}
  plant.k2: {distribution: uniform, low: 0.25, high: 2}
  plant.v2: {distribution: uniform, low: 0.25, high: 2}
  controller.initial.m1: {distribution: uniform, low: 1, high: 8}
  controller.initial.m2: {distribution: uniform, low: 1, high: 6}
  plant.torque_noise_Nm: {distribution: uniform, low: 0, high: 1.5}
samples: 240
convergence:
  tolerance_percent: 10
  min_hold_s: 1
