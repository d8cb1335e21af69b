# Paper Figs. 12-13: conductivity against closure pressure for monolayers of 20/40 proppant (Fig. 12: ceramic
# on Berea sandstone soaked 2 h and 21 d and on smooth Eagle Ford shale; Fig. 13: sand on the two sandstones),
# plus ceramic on rough shale (the experiment of Fig. 10, here through the `roughness` mechanism: seeded
# self-affine faces of 50 um RMS, an amplitude the paper does not give). The rock moduli are the paper's
# calibrated Table 2 (20 GPa at 2 h, 1 GPa at 21 d, 2 GPa shale); the sand crushes (mechanism `crushing`, the
# 50 MPa of Table 3). 6 series, one point each.
#
#   pwf paper fig12_13 [--scale reduced|paper|tiny] [--executor local|slurm|pbs] [--check]
#
# Scales (docs/paper.md): reduced 4 x 4 mm plates 3 mm thick (about 35 grains; the rough faces need a plate
# of a few 1 mm wavelengths), 0.04 mm voxels, rigid plates (coupling off, as fig16_17.yaml explains);
# paper 10 x 10 x 5 mm, 0.02 mm voxels;
# tiny (CI) 2.4 mm, rigid plates, 0.06 mm voxels, 41.4 MPa only, the four ceramic series.
name: fig12_13
base: ../ceramic_monolayer_sandstone_2h.yaml
series:
  ceramic_sandstone_2h: {rock: sandstone_2h}
  ceramic_sandstone_21d: {rock: sandstone_21d}
  ceramic_shale_smooth: {rock: shale_smooth}
  ceramic_shale_rough: {rock: shale_smooth, mechanisms: {roughness: {amplitude: 50 um}}}
  sand_sandstone_2h: {proppant: {type: sand, sieve: 20/40}, rock: sandstone_2h,
                      mechanisms: {crushing: {strength: 50 MPa}}}
  sand_sandstone_21d: {proppant: {type: sand, sieve: 20/40}, rock: sandstone_21d,
                       mechanisms: {crushing: {strength: 50 MPa}}}
scale: reduced
scales:
  reduced:
    set: {plates: {length_x: 4 mm, length_y: 4 mm, thickness: 3 mm}, coupling: {enabled: false},
          flow: {backend: lbm, voxel: 0.04 mm}}
  paper:
    set: {plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}, flow: {backend: lbm, voxel: 0.02 mm}}
  tiny:
    set:
      plates: {length_x: 2.4 mm, length_y: 2.4 mm, thickness: 5 mm}
      closure_pressures: [41.4 MPa]
      coupling: {enabled: false}
      flow: {backend: lbm, voxel: 0.06 mm}
    series: [ceramic_sandstone_2h, ceramic_sandstone_21d, ceramic_shale_smooth, ceramic_shale_rough]
slurm: {partition: batch, time: "04:00:00", memory: 16G, cpus: 2, account: myproject}
pbs:   {partition: workq, time: "04:00:00", memory: 16G, cpus: 2}
local: {jobs: 1}
