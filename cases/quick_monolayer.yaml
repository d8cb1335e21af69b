# The default case: a small 20/40 ceramic monolayer between Berea sandstone plates soaked 2 h
# (paper Table 2), compressed to the paper's four closure pressures. Finishes in a few minutes on 2 cores.
name: quick_monolayer
proppant:
  type: ceramic
  sieve: 20/40
concentration:
  layers: 1            # a full monolayer
rock: sandstone_2h
plates:
  length_x: 4 mm
  length_y: 4 mm
  thickness: 5 mm
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
