"""The solver chain, one module or subpackage per step in the order a run takes them:

1. ``pack``        the initial grains (size distribution, concentration, placement)
2. ``dem``         LIGGGHTS: the top plate servoed to each closure pressure, held to quasi-static
3. ``grains``      between pressures: the grain set with each grain's stress (paper Eq. 3) and the edits a
                   mechanism makes to it
4. ``rock``        dolfinx: the elastic FE rock plates under the contact loads
5. ``coupling``    the DEM and the FE plates exchanging contact loads and plate surfaces to a converged width
6. ``pore_space``  the pore space between the deformed faces, voxelized
7. ``flow``        lattice Boltzmann (lbmpy) or OpenFOAM: the permeability, and so the conductivity

``solver_process`` is the one runner every solver subprocess goes through. The formulas the chain shares with
the fast model live in :mod:`proppant_wf.physics`; the orchestration in :mod:`proppant_wf.workflow`.
"""
