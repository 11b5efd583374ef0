# The paper scenario, 40 s, with a payload picked up at t = 20 s: m2 steps from 4 to 6 kg.
name: payload
timing:
  duration_s: 40
plant:
  events:
    - {t_s: 20.0, parameter: m2, value: 6.0}
