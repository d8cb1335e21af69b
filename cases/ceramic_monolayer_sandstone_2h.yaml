# Ceramic 20/40 monolayer between Berea sandstone plates soaked 2 h (paper Figs. 7a, 8, 12), at the paper's model scale (10 x 10 mm plates, 5 mm thick).
name: ceramic_monolayer_sandstone_2h
proppant:
  type: ceramic
  sieve: 20/40
concentration:
  layers: 1
rock: sandstone_2h
plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
