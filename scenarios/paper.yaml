# The simulation of section 8 of Craig, Hsu & Sastry (1986), with what the paper leaves
# open fixed here: link lengths, viscous friction, gains, gamma, noise level and bounds.
name: paper
seed: 0
timing:
  rate_hz: 1000
  duration_s: 30
  mode: lockstep
bus:
  interface: virtual
  channel: canarm
  bitrate: 1000000
  nodes: [1, 2]          # joint j is driven by node nodes[j]
  tpdo2_every: 20        # statusword + torque actual every 20th SYNC (and on a state change)
arm:
  model: two_link
  l1_m: 1.0
  l2_m: 1.0
  g_mps2: 9.81
plant:                   # the true arm (eq. 41)
  m1: 4.0                # kg
  m2: 4.0                # kg
  k1: 2.0                # Nm, Coulomb
  v1: 1.5                # Nm s/rad, viscous
  k2: 1.0
  v2: 1.0
  torque_noise_Nm: 0.5   # Gaussian, per joint, a new sample each period
  coulomb_smoothing_radps: 0.005
  max_substep_s: 0.001   # RK4 substep bound
  initial_state: trajectory
  events: []
drive:
  rated_torque_Nm: 100   # per-mille torque is relative to this
  max_torque_Nm: 300     # saturation
  encoder_counts_per_rev: 1048576   # 2^20
controller:
  adaptive: true
  kp: [100, 100]
  kv: [20, 20]
  alpha: [5, 5]          # SPR (18): 0 < alpha < kv
  gamma: {m1: 30, m2: 30, k1: 30, v1: 30, k2: 30, v2: 30}
  initial: {m1: 3, m2: 2, k1: 0, v1: 0, k2: 0, v2: 0}
  bounds:
    m1: [0.5, 10]
    m2: [0.5, 10]
    k1: [0, 5]
    v1: [0, 5]
    k2: [0, 5]
    v2: [0, 5]
  delta: 0.1
  accel_cutoff_hz: null  # no low-pass on the differenced velocity
trajectory:              # eq. (45)
  kind: paper
  a: [0, 0]
  b: [0.5, 0.25]
output:
  trace_rate_hz: 100     # trace.csv rows per simulated second (at most one per cycle)
  plots: true
  compare_baseline: false
  tail_s: 5              # RMS servo error over the last tail_s seconds
