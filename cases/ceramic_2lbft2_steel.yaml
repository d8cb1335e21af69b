# Ceramic 20/40 at 2 lb/ft2 between steel plates: the paper's calibration test without embedment (Fig. 11).
# About 2,800 grains at the 10 x 10 mm scale: a long DEM run (tens of minutes on 2 cores).
name: ceramic_2lbft2_steel
proppant: {type: ceramic, sieve: 20/40}
concentration: {areal_density: 2 lb/ft2}
rock: steel
plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
closure_pressures: [6.9 MPa, 13.8 MPa, 27.6 MPa, 41.4 MPa]
