# Paper Figs. 20-21: fracture width reduction and conductivity against the rock's Young's modulus for
# monolayers of homogeneous 0.63 mm grains and of ceramic 20/40 with the ceramic size distribution of Fig. 3,
# at the four closure pressures. 2 series x 5 moduli = 10 points.
#
#   pwf paper fig20_21 [--scale reduced|paper|tiny] [--executor local|slurm|pbs] [--check]
#
# Scales (docs/paper.md): reduced 2.8 x 2.8 mm plates 3 mm thick, 0.04 mm voxels, rigid plates (coupling off,
# as fig16_17.yaml explains); paper 10 x 10 x 5 mm, 0.02 mm voxels; tiny (CI) 2.4 mm, rigid plates, 0.06 mm
# voxels, two moduli, 41.4 MPa only.
name: fig20_21
base: ../ceramic_monolayer_sandstone_2h.yaml
series:
  homogeneous: {proppant: {type: ceramic, diameter: 0.63 mm}}
  ceramic_distribution: {proppant: {type: ceramic, sieve: 20/40}}
grid:
  rock.youngs_modulus: [0.5 GPa, 1 GPa, 5 GPa, 20 GPa, 30 GPa]
scale: reduced
scales:
  reduced:
    set: {plates: {length_x: 2.8 mm, length_y: 2.8 mm, thickness: 3 mm}, coupling: {enabled: false},
          flow: {backend: lbm, voxel: 0.04 mm}}
  paper:
    set: {plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}, flow: {backend: lbm, voxel: 0.02 mm}}
  tiny:
    set:
      plates: {length_x: 2.4 mm, length_y: 2.4 mm, thickness: 5 mm}
      closure_pressures: [41.4 MPa]
      coupling: {enabled: false}
      flow: {backend: lbm, voxel: 0.06 mm}
    grid: {rock.youngs_modulus: [0.5 GPa, 30 GPa]}
slurm: {partition: batch, time: "04:00:00", memory: 16G, cpus: 2, account: myproject}
pbs:   {partition: workq, time: "04:00:00", memory: 16G, cpus: 2}
local: {jobs: 1}
