"""``fines``: fines shed by the grains (and crushed fragments) lodge in the flow channels.

A volume fraction x = ``fines_yield`` * sigma_s / 100 MPa of each grain (contact wear; sigma_s its
characteristic stress, Eq. 4) plus ``crush_fines`` of each crushed grain's volume turns into fines of
diameter ``size_ratio`` * d. Acts on the flow only: the width is unchanged.

Fast model: the fines raise the specific surface in Kozeny–Carman, 1/d_s -> (1 - x)/d_s + x/(size_ratio d_s).

Solver chain (``pore_space``): each grain's fines volume is shed at its contacts - the necks and throats where
the flow channels are narrowest (fragments without a contact shed theirs where they lie) - and fills the
nearest fluid voxels, each up to the fines' own packing (``PACKING``), before the next takes any
(physics/deposit.py). A voxel holding fines at solid fraction phi is a Brinkman medium of Carman
permeability k_s = d_f^2 (1 - phi)^3 / (180 phi^2), which the flow backends solve as a gray voxel
(chain/flow/gray.py; denser than the lattice Boltzmann can stand for, it is solid). The fines' volume is not
taken off the grains (a few per cent of it at most).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from proppant_wf.chain.flow import gray
from proppant_wf.mechanisms import Mechanism, Parameter, hooks
from proppant_wf.mechanisms.crushing import characteristic_stress
from proppant_wf.physics.deposit import deposit_fines
from proppant_wf.physics.porous import carman_permeability

STRESS_REF = 100e6
MAX_FINES = 0.5  # of a grain's volume
PACKING = 0.6  # solid fraction of lodged fines (random close packing of the fines themselves)


class Fines(Mechanism):
    name = "fines"
    parameters = (
        Parameter("fines_yield", "", (1e-5, 0.3), 0.01, "log-uniform", None,
                  doc="solid volume fraction turned to fines per 100 MPa of grain characteristic stress",
                  plausible=(1e-5, 0.05),
                  plausible_reason="the API RP 19C crush classes allow at most 10 % fines at the class stress, where "
                                   "grains carry 100-200 MPa: a few per cent per 100 MPa at most"),
        Parameter("size_ratio", "", (0.005, 0.5), 0.05, "log-uniform", None, fit=False,
                  doc="fines diameter over grain diameter"),
        Parameter("crush_fines", "", (0.0, 0.5), 0.1, "uniform", None, fit=False,
                  doc="volume fraction of a crushed grain that turns into fines"),
    )
    doc = "Fines block flow channels (permeability only)."
    chain_hooks = (hooks.PORE_SPACE,)

    def fast_pore(self, state, params):
        sigma = characteristic_stress(state.force, state.radius)
        x = np.clip(params["fines_yield"] * sigma / STRESS_REF + params["crush_fines"] * state.crushed, 0.0, 0.5)
        state.fines = x
        state.sauter = 1.0 / ((1.0 - x) / state.sauter + x / (params["size_ratio"] * state.sauter))

    def shed(self, grains: hooks.GrainSet, pack_grains: int, params) -> np.ndarray:
        """Each grain's fines volume (m^3): contact wear plus, for a fragment, its share of the crushed grain."""
        volume = 4.0 / 3.0 * np.pi * grains.radius**3
        wear = np.clip(params["fines_yield"] * grains.octahedral_shear_stress / STRESS_REF, 0.0, MAX_FINES)
        fragment = grains.grain_id > pack_grains
        return volume * np.minimum(wear + params["crush_fines"] * fragment, MAX_FINES)

    def sources(self, grains: hooks.GrainSet, volume: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where the fines start: each grain's volume split evenly over its contacts, or at its centre."""
        pairs = grains.contact_grains if grains.contact_grains is not None else np.zeros((0, 2), int)
        points = grains.contact_point if grains.contact_point is not None else np.zeros((0, 3))
        row = {int(g): i for i, g in enumerate(grains.grain_id)}
        owners = [(c, row[int(g)]) for c in range(len(pairs)) for g in pairs[c] if int(g) in row]
        count = np.bincount([i for _, i in owners], minlength=grains.count)
        at_contacts = [(points[c], volume[i] / count[i]) for c, i in owners]
        alone = [(grains.position[i], volume[i]) for i in np.flatnonzero(count == 0) if volume[i] > 0]
        both = at_contacts + alone
        return np.array([p for p, _ in both]).reshape(-1, 3), np.array([v for _, v in both])

    def pore_space(self, pores: hooks.PoreSpaceField, params) -> hooks.PoreSpaceField:
        if pores.grains is None:
            return pores
        volume = self.shed(pores.grains, pores.pack_grains, params)
        points, volumes = self.sources(pores.grains, volume)
        solid = np.asarray(pores.solid_fraction) >= 1.0
        reach = 2.0 * float(np.mean(pores.grains.radius))
        fines, _left = deposit_fines(solid, pores.voxel, np.asarray(pores.origin), points, volumes, PACKING, reach)
        d_fines = params["size_ratio"] * 2.0 * float(np.mean(pores.grains.radius))
        lodged = fines > 0.0
        fraction = np.array(pores.solid_fraction, dtype=float)
        k_s = carman_permeability(d_fines, fines[lodged])
        fraction[lodged] = np.maximum(fraction[lodged], gray.fraction_for(k_s, pores.voxel))
        return dataclasses.replace(pores, solid_fraction=fraction)


MECHANISM = Fines
