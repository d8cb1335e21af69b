# Ceramic 20/40 monolayer between smooth Eagle Ford shale plates (paper Figs. 9, 10, 12), at the paper's model scale (10 x 10 mm plates, 5 mm thick).
name: ceramic_monolayer_shale_smooth
proppant:
  type: ceramic
  sieve: 20/40
concentration:
  layers: 1
rock: shale_smooth
plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
