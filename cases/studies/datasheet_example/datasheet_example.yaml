name: datasheet_example
description: >-
  ILLUSTRATIVE EXAMPLE of studies built from data-sheet tables (psi, md-ft, darcy, lb/ft2, 50 h per stress,
  temperature, fluid). The two sheets hold invented numbers; they are neither measured nor published data.
base:
  proppant: {type: ceramic, sieve: 20/40}
  concentration: {layers: 1}
  rock: sandstone_2h
  plates: {length_x: 10 mm, length_y: 10 mm, thickness: 5 mm}
free: [conductivity_scale]
model: {mechanisms: {}}
series:
  - name: ceramic_2040_2lb
    # the sheet states 2 lb/ft2: the override replaces the base's `layers: 1`
    overrides: {concentration: {areal_density: 2 lb/ft2}}
    uncertainty: {conductivity: 10 %}      # data sheets give no uncertainty: say it here
    data: ceramic_2040_sheet.csv
  - name: sand_3050_1lb
    overrides: {proppant: {type: sand, sieve: 30/50}, concentration: {areal_density: 1 lb/ft2}}
    uncertainty: {conductivity: 10 %}      # permeability x width -> conductivity; the width is not compared
    data: sand_3050_sheet.csv
