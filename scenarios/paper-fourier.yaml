# The paper's arm (section 8) on a Fourier excitation for identification: `canarm excite paper
# --base-hz 0.2 --periods 12` (Swevers et al. 1997), 5 harmonics of 0.2 Hz per joint, coefficients chosen
# for the condition number of the regressor (43)-(44) over one period within |q| <= 1 rad, |qd| <= 3 rad/s
# and 80 % of the torque limit.  Everything else is the `paper` scenario's.  60 s: 12 periods;
# `canarm run paper-fourier` then `canarm identify runs/.../bus.log paper-fourier`.
name: paper-fourier
timing:
  duration_s: 60
trajectory:
  kind: fourier
  offsets_rad: [0.0, 0.0]
  base_hz: 0.2
  fourier:
    - {a: [0.26506, -0.336964, -0.061342, -0.076353, 0.243978], b: [-0.362816, -0.204054, 0.066665, 0.470939, 0.03111]}
    - {a: [-0.484104, -0.424801, -0.037106, 0.201011, -0.484933], b: [0.685578, 0.018893, 0.023141, -1.027134, -0.063777]}
