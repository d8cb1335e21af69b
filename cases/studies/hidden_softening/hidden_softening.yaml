name: hidden_softening
description: 'synthetic: hidden softening (seed 7); true modulus_ratio=0.05, time_constant=3
  d'
base:
  proppant:
    type: ceramic
    sieve: 20/40
  concentration:
    layers: 1
  rock: sandstone_2h
  plates:
    length_x: 10 mm
    length_y: 10 mm
    thickness: 5 mm
  closure_pressures:
  - 6.9 MPa
  - 13.8 MPa
  - 27.6 MPa
  - 41.4 MPa
free: []
model:
  mechanisms: {}
series:
- name: ceramic_2h
  overrides: {}
  conditions:
    soak_time: 2 h
  data: ceramic_2h.csv
- name: ceramic_21d
  overrides: {}
  conditions:
    soak_time: 21 d
  data: ceramic_21d.csv
- name: sand_2h
  overrides:
    proppant:
      type: sand
      sieve: 20/40
  conditions:
    soak_time: 2 h
  data: sand_2h.csv
- name: sand_21d
  overrides:
    proppant:
      type: sand
      sieve: 20/40
  conditions:
    soak_time: 21 d
  data: sand_21d.csv
- name: ceramic_2layer_2h
  overrides:
    concentration:
      layers: 2
  conditions:
    soak_time: 2 h
  data: ceramic_2layer_2h.csv
- name: ceramic_hold_2h
  overrides: {}
  conditions:
    soak_time: 2 h
  data: ceramic_hold_2h.csv
