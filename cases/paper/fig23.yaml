# Paper Fig. 23: embedment ratio and conductivity against closure pressure with crushing sand (mechanism
# `crushing`: Eq. 5 on each grain's contact stress, four fragments per crushed grain, the 50 MPa of Table 3 for
# every grain as the paper has it - weibull_modulus 1000 is that sharp criterion; the mechanism's default 3
# spreads the strengths and breaks the weakest large grains from 6.9 MPa, docs/paper.md):
# monolayers of sand 20/40 and 40/70 (the sand size distribution of Fig. 3), of homogeneous 0.63 mm sand, and
# two layers of sand 20/40, on rock of 1 and 20 GPa. 4 series x 2 moduli = 8 points.
#
#   pwf paper fig23 [--scale reduced|paper|tiny] [--executor local|slurm|pbs] [--check]
#
# Scales (docs/paper.md): reduced 2.8 x 2.8 mm plates 3 mm thick, 0.04 mm voxels (fragments of R/3 of a 40/70
# grain are not resolved: they count as fines where the `fines` mechanism is on, here they are voxelized as
# spheres), rigid plates; paper 10 x 10 x 5 mm, 0.02 mm voxels; tiny (CI) 2.4 mm, rigid plates,
# 0.06 mm voxels, sand 20/40 and two layers on 1 GPa at 6.9 and 41.4 MPa.
name: fig23
base: ../sand_monolayer_sandstone_2h.yaml
series:
  sand_20_40: {proppant: {type: sand, sieve: 20/40}, concentration: {layers: 1}}
  sand_40_70: {proppant: {type: sand, sieve: 40/70}, concentration: {layers: 1}}
  homogeneous: {proppant: {type: sand, diameter: 0.63 mm}, concentration: {layers: 1}}
  two_layers: {proppant: {type: sand, sieve: 20/40}, concentration: {layers: 2}}
grid:
  rock.youngs_modulus: [1 GPa, 20 GPa]
scale: reduced
scales:
  reduced:
    set: {plates: {length_x: 2.8 mm, length_y: 2.8 mm, thickness: 3 mm}, coupling: {enabled: false},
          flow: {backend: lbm, voxel: 0.04 mm},
          mechanisms: {crushing: {strength: 50 MPa, weibull_modulus: 1000}}}
  paper:
    set: {plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}, flow: {backend: lbm, voxel: 0.02 mm},
          mechanisms: {crushing: {strength: 50 MPa, weibull_modulus: 1000}}}
  tiny:
    set:
      plates: {length_x: 2.4 mm, length_y: 2.4 mm, thickness: 5 mm}
      closure_pressures: [6.9 MPa, 41.4 MPa]
      coupling: {enabled: false}
      flow: {backend: lbm, voxel: 0.06 mm}
      # a 0.1 mm comminution limit (default 0.05 mm) shortens the cascades that CI pays for
      mechanisms: {crushing: {strength: 50 MPa, weibull_modulus: 1000, min_fragment_radius: 0.1 mm}}
    grid: {rock.youngs_modulus: [1 GPa]}
    series: [sand_20_40, two_layers]
slurm: {partition: batch, time: "08:00:00", memory: 32G, cpus: 4, account: myproject}
pbs:   {partition: workq, time: "08:00:00", memory: 32G, cpus: 4}
local: {jobs: 1}
