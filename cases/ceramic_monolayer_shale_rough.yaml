# Ceramic 20/40 monolayer between rough Eagle Ford shale plates (fractures induced along the bedding plane;
# paper Figs. 9, 10, 12), at the paper's model scale. The face amplitude is not in the paper: 50 um is an
# assumption to be calibrated against measurements (pwf calibrate --add roughness).
name: ceramic_monolayer_shale_rough
proppant:
  type: ceramic
  sieve: 20/40
concentration:
  layers: 1
rock: shale_smooth
plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
mechanisms:
  roughness: {amplitude: 50 um}
