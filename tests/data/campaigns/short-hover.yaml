# A short hover for the campaign tests: up to 1 m, 1 s hold, down (about 5 s simulated).
mission:
  - takeoff: {altitude_m: 1.0, speed_mps: 1.0}
  - hold: {duration_s: 1.0}
  - land: {speed_mps: 0.4}
