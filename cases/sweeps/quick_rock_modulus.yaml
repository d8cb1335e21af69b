# A first sweep to try: the default quick case (../quick_monolayer.yaml: a 4 x 4 mm 20/40 ceramic monolayer,
# four closure pressures) on three rocks from soft to stiff. Three points of a few minutes each:
#
#   pwf sweep cases/sweeps/quick_rock_modulus.yaml --dry-run          # the points
#   pwf sweep cases/sweeps/quick_rock_modulus.yaml --jobs 2           # run them (runs/quick_rock_modulus/)
#   pwf status cases/sweeps/quick_rock_modulus.yaml
#   pwf collect cases/sweeps/quick_rock_modulus.yaml                  # one table and a plot per swept field
#
# The points share one stage store: the pack is built once. See docs/sweeps.md.
name: quick_rock_modulus
base: ../quick_monolayer.yaml
grid:
  rock.youngs_modulus: [2 GPa, 8 GPa, 30 GPa]
