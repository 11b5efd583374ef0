# The vcan tier's real-time HIL scenario on two CAN buses (tests/test_vcan.py): vcan-hil.yaml
# with each drive on a bus of its own (bus.buses; the test maps them to vcan1 and vcan2 with
# --channel vcan1,vcan2).  Everything else is vcan-hil.yaml's, and so is the reason for it:
#
# scripts/vcan-vm runs it in a VM under software emulation, where Python runs 25-100x slower
# than on the host: a control cycle takes several ms, an RK4 substep of the arm ~1 ms, and
# starting a process with numpy and python-can ~30 s.  The paper's 1 kHz (and anything above
# ~30 Hz) cannot be held there, and the paper's gains are unstable below ~50 Hz.  So this is
# the same arm on a slower, gentler task that a 20 Hz loop tracks well: lower gains, slow
# sines, the estimates starting at the true values with a small adaptation gain (the
# adaptive law runs every cycle but does not dominate), less torque noise, and wall-clock
# watchdogs far wider than the VM's stalls.  What the tier checks is function (frames, the
# CiA 402 sequence, tracking against the same scenario in lockstep), not timing.
name: vcan-hil-buses
timing:
  rate_hz: 20
bus:
  tpdo2_every: 4                  # a statusword every 0.2 s
  buses:
    - {channel: can0, nodes: [1]}
    - {channel: can1, nodes: [2]}
plant:
  torque_noise_Nm: 0.1
  coulomb_smoothing_radps: 0.02   # allows the 10 ms RK4 substep below
  max_substep_s: 0.01             # 5 substeps per period instead of 50
drive:
  rpdo_timeout_ms: 1000
  sync_timeout_periods: 10        # 500 ms without SYNC
controller:
  kp: [16, 16]
  kv: [8, 8]
  alpha: [2, 2]
  gamma: 1
  initial: {m1: 4, m2: 4, k1: 2, v1: 1.5, k2: 1, v2: 1}
  bringup_timeout_s: 20
  heartbeat_timeout_ms: 3000
  max_missed_feedback: 10
trajectory:
  kind: sines
  offsets_rad: [0.0, 0.5]
  sines:
    - [{amplitude_rad: 0.3, omega_radps: 1.0, phase_rad: 0.0}]
    - [{amplitude_rad: 0.2, omega_radps: 1.0, phase_rad: 1.5708}]
output:
  trace_rate_hz: 20
  tail_s: 1                       # report.tracking.rms_error_rad over the last second
  plots: false
drives:
  default:
    # each SDO transfer of the commissioning may wait this long: under emulation on a busy host
    # an answer took over the default 50 ms, and the retry then met the first answer late
    sdo_timeout_ms: 1000
