# The UR5e of `ur5-payload` (scenarios/arms/ur5e.urdf) carrying its 2.5 kg payload from t = 0, on a Fourier
# excitation for identification: `canarm excite ur5-payload --set plant.payload=... --set plant.events=[]`
# (Swevers et al. 1997), 5 harmonics of 0.1 Hz per joint, coefficients chosen for the condition number of the
# adapted groups' regressor (payload and friction) over one period (47.5; the sines of `ur5-payload`: 93.6),
# within |q - q0| <= 1 rad, |qd| <= 0.9 x the URDF's limits and 80 % of each joint's effort limit.
# `canarm run ur5-fourier` then `canarm identify runs/.../bus.log ur5-fourier`.
name: ur5-fourier
seed: 0
timing:
  rate_hz: 1000
  duration_s: 30
  mode: lockstep
bus:
  interface: virtual
  bitrate: 1000000
  tpdo2_every: 20
  buses:
    - {channel: can0, nodes: [1, 2]}   # shoulder pan, shoulder lift
    - {channel: can1, nodes: [3, 4]}   # elbow, wrist 1
    - {channel: can2, nodes: [5, 6]}   # wrist 2, wrist 3
arm:
  model: urdf
  urdf: arms/ur5e.urdf
  tool_frame: tool0
  # Rotor inertia through the gear (I_rotor N^2, harmonic drives of ratio ~100), known from the
  # drive's data sheet; the URDF has no element for it.  Assumed, not published by UR.
  armature_kgm2: [0.3, 0.3, 0.2, 0.05, 0.05, 0.05]
  g_mps2: 9.81
plant:
  payload: {mass_kg: 2.5, com_m: [0.0, 0.0, 0.05], inertia: [0.004, 0.004, 0.003]}   # from t = 0
  friction:                            # the true joint friction (the URDF says zero)
    coulomb_Nm: [3.0, 3.0, 2.0, 0.3, 0.3, 0.3]
    viscous_Nms: [4.0, 4.0, 2.0, 0.2, 0.2, 0.2]
  torque_noise_Nm: 0.2
  coulomb_smoothing_radps: 0.005
  max_substep_s: 0.001
  initial_state: trajectory
  events: []
drive:
  rated_torque_Nm: 50                  # per mille of 50 Nm: a 0.05 Nm torque step
  max_torque_Nm: 150                   # the wire's range; each joint saturates at its URDF effort limit
  encoder_counts_per_rev: 1048576
controller:
  adaptive: true
  kp: 400
  kv: 40
  alpha: 10
  adapt: [payload, friction]
  adapt_settings:
    payload:                           # m, hx, hy, hz, Ixx, Ixy, Iyy, Ixz, Iyz, Izz (tool frame)
      gamma: [2.0, 0.02, 0.02, 0.02, 0.002, 0.002, 0.002, 0.002, 0.002, 0.002]
      initial: 0
      low: [0.0, -0.5, -0.5, -0.5, -0.1, -0.1, -0.1, -0.1, -0.1, -0.1]
      high: [5.0, 0.5, 0.5, 0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
    friction:                          # (coulomb, viscous) per joint; the wrists' M is ~10x smaller
      gamma: [40, 40, 40, 40, 40, 40, 2, 2, 2, 2, 2, 2]
      initial: 0
      low: 0
      high: 10
  delta: 0.01
trajectory:
  kind: fourier
  offsets_rad: [0.0, -1.6, 1.6, -1.6, -1.6, 0.0]
  base_hz: 0.1
  fourier:
    - {a: [-0.110516, -0.354338, -0.004156, 0.11359, -0.085609], b: [0.516656, 0.011407, -0.147251, 0.210655, 0.18504]}
    - {a: [-0.163912, -0.372129, -0.002532, 0.113072, -0.145502], b: [0.405815, 0.216219, -0.196576, 0.302724, -0.105609]}
    - {a: [0.068806, -0.120275, 0.283534, -0.114959, 0.07431], b: [-0.019171, 0.202526, -0.245949, 0.262147, -0.225573]}
    - {a: [-0.446255, -0.003059, 0.234361, -0.127102, 0.18991], b: [0.02555, 0.21391, 0.338459, -0.023005, -0.038469]}
    - {a: [-0.114665, -0.100998, 0.060825, -0.239224, -0.045862], b: [-0.031268, 0.100523, 0.122868, -0.695224, -0.403989]}
    - {a: [-0.153413, -0.500433, -0.366793, 0.213697, -0.177775], b: [-0.190337, 0.157588, 0.255408, -0.040355, 0.166536]}
output:
  trace_rate_hz: 100
  plots: true
  compare_baseline: false
  tail_s: 5
