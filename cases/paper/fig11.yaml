# Paper Fig. 11: ceramic 20/40 (the ceramic size distribution of Fig. 3) at 2 lb/ft2 between steel plates:
# no embedment, the width falls by compaction and rearrangement only. The paper calibrated the ceramic's
# microproperties on this curve (Table 1); docs/paper.md ("Calibration") widens the grid below to do the same
# here (the grain's Young's modulus for the Hertz law, its friction).
#
#   pwf paper fig11 [--scale reduced|paper|tiny] [--executor local|slurm|pbs]
#
# Scales (docs/paper.md): reduced 2.8 x 2.8 mm plates (2 lb/ft2 is about 5 layers: about 100 grains), 0.04 mm
# voxels, steel plates rigid (coupling off: a 200 GPa plate deforms by well under a micrometre here);
# paper 10 x 10 x 5 mm, 0.02 mm voxels (about 2,800 grains); tiny (CI) 2 mm, two pressures, 0.06 mm voxels.
name: fig11
base: ../ceramic_2lbft2_steel.yaml
grid:
  proppant.friction: [0.5]                   # Table 1
scale: reduced
scales:
  reduced:
    set: {plates: {length_x: 2.8 mm, length_y: 2.8 mm, thickness: 3 mm}, coupling: {enabled: false},
          flow: {backend: lbm, voxel: 0.04 mm}}
  paper:
    set: {plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}, flow: {backend: lbm, voxel: 0.02 mm}}
  tiny:
    set:
      plates: {length_x: 2 mm, length_y: 2 mm, thickness: 3 mm}
      closure_pressures: [13.8 MPa, 41.4 MPa]
      coupling: {enabled: false}
      flow: {backend: lbm, voxel: 0.06 mm}
slurm: {partition: batch, time: "08:00:00", memory: 32G, cpus: 4, account: myproject}
pbs:   {partition: workq, time: "08:00:00", memory: 32G, cpus: 4}
local: {jobs: 1}
