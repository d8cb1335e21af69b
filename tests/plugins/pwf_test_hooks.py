"""Test-only mechanisms, one per solver-chain hook, found through the ``proppant_wf.mechanisms`` entry point
group (``pwf_test_hooks-0.1.dist-info`` beside this file, on PYTHONPATH in tests/test_chain_hooks.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from proppant_wf.mechanisms import Mechanism, Parameter, hooks


class Shrink(Mechanism):
    """Grains larger than ``max_radius`` shrink to it and grains smaller than ``min_radius`` are taken out.

    Idempotent, as a between_increments hook must be for its cascade to end: the chain holds again at the same
    pressure while the hook changes the grains.
    """

    name = "test_shrink"
    parameters = (Parameter("max_radius", "mm", (0.0, 1e-3), 0.36e-3, dimension="length"),
                  Parameter("min_radius", "mm", (0.0, 1e-3), 0.0, dimension="length"))
    chain_hooks = (hooks.BETWEEN_INCREMENTS,)

    def between_increments(self, grains, params):
        keep = grains.radius >= params["min_radius"]
        radius = np.minimum(grains.radius[keep], params["max_radius"])
        if keep.all() and np.array_equal(radius, grains.radius):
            return grains
        return dataclasses.replace(grains, grain_id=grains.grain_id[keep], position=grains.position[keep],
                                   radius=radius, stress=grains.stress[keep],
                                   octahedral_shear_stress=grains.octahedral_shear_stress[keep])


class Bump(Mechanism):
    """A sinusoidal bottom face (one wavelength over the cell) of the given amplitude."""

    name = "test_bump"
    parameters = (Parameter("amplitude", "um", (0.0, 1e-3), 40e-6, dimension="length"),)
    chain_hooks = (hooks.PLATE_FACES,)

    def plate_faces(self, faces, params):
        x = faces.x[:, None] / faces.x[-1]
        bump = params["amplitude"] * np.sin(2 * np.pi * x) * np.ones_like(faces.bottom)
        return dataclasses.replace(faces, bottom=faces.bottom + bump)


class Clog(Mechanism):
    """The lowest fluid layers of the pore space turn solid."""

    name = "test_clog"
    parameters = (Parameter("layers", "", (1.0, 10.0), 2.0),)
    chain_hooks = (hooks.PORE_SPACE,)

    def pore_space(self, pores, params):
        fraction = np.array(pores.solid_fraction)
        fluid_layers = np.flatnonzero((fraction < 1.0).any(axis=(0, 1)))
        fraction[:, :, fluid_layers[: int(params["layers"])]] = 1.0
        return dataclasses.replace(pores, solid_fraction=fraction)


class Scale(Mechanism):
    """The permeability times a factor."""

    name = "test_scale"
    parameters = (Parameter("factor", "", (0.01, 100.0), 0.5),)
    chain_hooks = (hooks.PERMEABILITY,)

    def permeability(self, k, params):
        return dataclasses.replace(k, kx=k.kx * params["factor"], ky=k.ky * params["factor"])


class FastOnly(Mechanism):
    """Acts in the fast model only: no chain hook."""

    name = "test_fast_only"
    parameters = ()

    def fast_material(self, state, params):
        pass
