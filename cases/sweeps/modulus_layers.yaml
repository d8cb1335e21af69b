# The sweep of docs/sweeps.md at the paper's 10 x 10 mm model scale: rock stiffness against the number of
# proppant layers on Berea sandstone soaked 2 h (15 points; hours on a workstation, minutes per point on a
# cluster). On a Slurm cluster:
#
#   pwf sweep cases/sweeps/modulus_layers.yaml --executor slurm
#   pwf status cases/sweeps/modulus_layers.yaml
#   pwf collect cases/sweeps/modulus_layers.yaml
#
# Set the partition and account to your cluster's (they are checked before any script is written).
name: modulus_layers
base: ../ceramic_monolayer_sandstone_2h.yaml
grid:                                          # every combination ...
  rock.youngs_modulus: [0.5 GPa, 1 GPa, 5 GPa, 20 GPa, 30 GPa]
  concentration.layers: [1, 2, 3]
# design:                                      # ... or a seeded Latin hypercube instead of the grid
#   method: latin_hypercube
#   count: 50
#   seed: 1
#   bounds: {rock.youngs_modulus: [0.5 GPa, 30 GPa]}
slurm: {partition: batch, time: "02:00:00", memory: 8G, cpus: 2, account: myproject}
pbs:   {partition: workq, time: "02:00:00", memory: 8G, cpus: 2}
