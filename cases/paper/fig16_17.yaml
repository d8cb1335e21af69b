# Paper Figs. 16-17: embedment depth (Fig. 16), fracture width reduction and conductivity (Fig. 17) against
# the rock plate's Young's modulus, 0.5-30 GPa, for one, two and three layers of ceramic 20/40 (the ceramic
# size distribution of Fig. 3) at the four closure pressures. 3 series x 5 moduli = 15 points.
#
#   pwf paper fig16_17                      # reduced scale, local pool (runs/fig16_17-reduced/)
#   pwf paper fig16_17 --scale paper --executor slurm
#   pwf paper fig16_17 --check              # the paper's conclusions 3 and 4 on the collected table
#
# Scales (docs/paper.md):
#   reduced  2.8 x 2.8 mm plates (about 20 grains a layer instead of about 230 at 10 x 10 mm: the DEM scales
#            with the grains), rigid plates (coupling off: the rock's modulus acts through the Hertz wall
#            contact, which carries the local indentation; the coupled FE plates did not converge in 12
#            iterations on a 3-layer 3 mm pack and took 7 min a point here), 0.05 mm voxels (12-13 across a
#            20/40 grain; the paper's 0.02 mm costs about 15x more). Fits 30 minutes on 2 free cores; the pack
#            is too small to average the size distribution, so single points scatter more than at 10 mm.
#   paper    the paper's model: 10 x 10 mm plates 5 mm thick, 30 x 30 x 15 rock cells, 0.02 mm voxels.
#   tiny     the CI scale of tests/test_paper.py: 2.4 x 2.4 mm, rigid plates (the rock's modulus acts
#            through the Hertz wall contact only), 0.06 mm voxels, 41.4 MPa only, three moduli, 1 and 2 layers.
name: fig16_17
base: ../ceramic_monolayer_sandstone_2h.yaml
series:
  monolayer: {concentration.layers: 1}
  two_layers: {concentration.layers: 2}
  three_layers: {concentration.layers: 3}
grid:
  rock.youngs_modulus: [0.5 GPa, 1 GPa, 5 GPa, 20 GPa, 30 GPa]
scale: reduced
scales:
  reduced:
    set: {plates: {length_x: 2.8 mm, length_y: 2.8 mm, thickness: 3 mm}, coupling: {enabled: false},
          flow: {backend: lbm, voxel: 0.05 mm}}
  paper:
    set: {plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}, flow: {backend: lbm, voxel: 0.02 mm}}
  tiny:
    set:
      plates: {length_x: 2.4 mm, length_y: 2.4 mm, thickness: 5 mm}
      closure_pressures: [41.4 MPa]
      coupling: {enabled: false}
      flow: {backend: lbm, voxel: 0.06 mm}
    grid: {rock.youngs_modulus: [0.5 GPa, 5 GPa, 30 GPa]}
    series: [monolayer, two_layers]
slurm: {partition: batch, time: "04:00:00", memory: 16G, cpus: 2, account: myproject}
pbs:   {partition: workq, time: "04:00:00", memory: 16G, cpus: 2}
local: {jobs: 1}
