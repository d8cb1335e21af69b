# 2 layers of ceramic 20/40 between sandstone plates soaked 21 d (paper Figs. 14, 16, 17).
name: ceramic_2layer_sandstone_21d
proppant: {type: ceramic, sieve: 20/40}
concentration: {layers: 2}
rock: sandstone_21d
plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
