# Paper Figs. 18-19: fracture width reduction and conductivity against the rock's Young's modulus for
# monolayers of 20/40, 40/70 and 100-mesh proppant (each the ceramic size distribution of Fig. 3 on its
# sieve range) at the four closure pressures. 3 series x 5 moduli = 15 points.
#
#   pwf paper fig18_19 [--scale reduced|paper|tiny] [--executor local|slurm|pbs] [--check]
#
# Scales (docs/paper.md): reduced 2 x 2 mm plates 2 mm thick (a full monolayer of 100 mesh is already about
# 170 grains there, of 20/40 about 9: the small grains set the cost), the paper's 0.02 mm voxels (7.5 across
# a 100-mesh grain, about 4 across its gap compressed on 0.5 GPa rock: marginal, see below; the domain is small
# enough to afford them), rigid plates; paper 10 x 10 x 5 mm, 0.02 mm voxels;
# tiny (CI) 2.4 mm, rigid plates, 0.03 mm voxels, 20/40 and 40/70, two moduli, 41.4 MPa only. (At 0.06 mm the
# 0.21 mm gap of 40/70 on 0.5 GPa rock was 3.5 voxels across and the lattice-Boltzmann conductivity came out
# negative, -6.7 mD*ft: a 40/70 monolayer needs at least about 7 voxels across its compressed gap.)
name: fig18_19
base: ../ceramic_monolayer_sandstone_2h.yaml
series:
  mesh_20_40: {proppant: {type: ceramic, sieve: 20/40}}
  mesh_40_70: {proppant: {type: ceramic, sieve: 40/70}}
  mesh_100: {proppant: {type: ceramic, sieve: "100"}}
grid:
  rock.youngs_modulus: [0.5 GPa, 1 GPa, 5 GPa, 20 GPa, 30 GPa]
scale: reduced
scales:
  reduced:
    set: {plates: {length_x: 2 mm, length_y: 2 mm, thickness: 2 mm}, coupling: {enabled: false},
          flow: {backend: lbm, voxel: 0.02 mm}}
  paper:
    set: {plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}, flow: {backend: lbm, voxel: 0.02 mm}}
  tiny:
    set:
      plates: {length_x: 2.4 mm, length_y: 2.4 mm, thickness: 5 mm}
      closure_pressures: [41.4 MPa]
      coupling: {enabled: false}
      flow: {backend: lbm, voxel: 0.03 mm}
    grid: {rock.youngs_modulus: [0.5 GPa, 30 GPa]}
    series: [mesh_20_40, mesh_40_70]
slurm: {partition: batch, time: "08:00:00", memory: 32G, cpus: 4, account: myproject}
pbs:   {partition: workq, time: "08:00:00", memory: 32G, cpus: 4}
local: {jobs: 1}
