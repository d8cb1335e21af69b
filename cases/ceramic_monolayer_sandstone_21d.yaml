# Ceramic 20/40 monolayer between Berea sandstone plates soaked 21 d (paper Figs. 7b, 8, 12), at the paper's model scale (10 x 10 mm plates, 5 mm thick).
name: ceramic_monolayer_sandstone_21d
proppant:
  type: ceramic
  sieve: 20/40
concentration:
  layers: 1
rock: sandstone_21d
plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
