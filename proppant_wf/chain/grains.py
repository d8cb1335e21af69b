"""The grain set between load increments: read from a DEM step with each grain's stress (paper Eq. 3), and
the edits a mechanism makes to it, turned into LIGGGHTS commands for the next step (``edits.in``).

A :meth:`~proppant_wf.mechanisms.Mechanism.between_increments` hook gets the :class:`GrainSet` after each
closure pressure's hold and returns the set it wants; :func:`grain_edits` is the difference, which the next
DEM step applies right after its restart (``run 0``, then ``include edits.in``): grains created first (so
that LIGGGHTS never reuses a deleted id), then sizes and positions set, then grains deleted.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proppant_wf.case import Case
from proppant_wf.case.units import exact
from proppant_wf.chain.dem import GRAIN_TYPE
from proppant_wf.chain.pack import Pack
from proppant_wf.mechanisms.hooks import GrainSet
from proppant_wf.physics.grain_stress import grain_stress, octahedral_shear_stress

EDITS_FILE = "edits.in"


def grain_set(dem_npz: Path, case: Case) -> GrainSet:
    """The grains of a finished DEM step with the stress inside each from all its contacts (Eq. 3)."""
    with np.load(dem_npz) as d:
        ids, position, radius = d["grain_id"], d["position"], d["radius"]
        stress = grain_stress(ids, position, radius, wall_grain=d["wall_contact_grain"],
                              wall_point=d["wall_contact_point"], wall_force=d["wall_contact_force"],
                              pair_ids=d["pair_contact_ids"][:, :2], pair_force=d["pair_contact_force"],
                              box_x=case.plates.length_x, box_y=case.plates.length_y)
        pressure = float(d["closure_pressure"])
    return GrainSet(ids.copy(), position.copy(), radius.copy(), stress, octahedral_shear_stress(stress), pressure,
                    case.proppant.name)


@dataclass(frozen=True)
class GrainEdits:
    """What the next DEM step changes in the restarted grain set (ids are LIGGGHTS atom ids)."""

    first_new_id: int  # the id LIGGGHTS gives the first created grain (one past the largest id so far)
    created: np.ndarray  # (K, 4): x, y, z, radius of new grains
    changed: np.ndarray  # (C, 5): id, x, y, z, radius of grains moved or resized
    deleted: np.ndarray  # (D,) ids

    @property
    def empty(self) -> bool:
        return not (len(self.created) or len(self.changed) or len(self.deleted))

    def key(self) -> dict[str, list]:
        """The edits as plain data, for the next step's stage key."""
        return {"created": self.created.tolist(), "changed": self.changed.tolist(), "deleted": self.deleted.tolist()}


def grain_edits(before: GrainSet, after: GrainSet) -> GrainEdits | None:
    """The difference of two grain sets (``None`` when they are the same grains at the same places)."""
    new = after.grain_id == GrainSet.NEW_GRAIN
    index = {int(g): i for i, g in enumerate(before.grain_id)}
    unknown = sorted(set(after.grain_id[~new].tolist()) - set(index))
    if unknown:
        raise ValueError(f"between_increments returned grain ids the DEM does not have: {unknown[:5]}")
    kept = after.grain_id[~new]
    rows = np.array([index[int(g)] for g in kept], dtype=int)
    moved = ~(np.all(after.position[~new] == before.position[rows], axis=1)
              & (after.radius[~new] == before.radius[rows]))
    changed = np.column_stack([kept[moved], after.position[~new][moved], after.radius[~new][moved]])
    created = np.column_stack([after.position[new], after.radius[new]])
    deleted = np.setdiff1d(before.grain_id, kept)
    edits = GrainEdits(int(before.grain_id.max()) + 1, created.reshape(-1, 4), changed.reshape(-1, 5), deleted)
    return None if edits.empty else edits


def edits_deck(edits: GrainEdits, density: float) -> str:
    """LIGGGHTS commands that apply ``edits`` (``density``: the DEM's grain density, kg/m^3)."""
    lines = [f"# {len(edits.created)} created, {len(edits.changed)} changed, {len(edits.deleted)} deleted"]
    for k, (x, y, z, r) in enumerate(edits.created):
        lines.append(f"create_atoms {GRAIN_TYPE} single {exact(x)} {exact(y)} {exact(z)} units box remap yes")
        lines.append(f"set atom {edits.first_new_id + k} diameter {exact(2 * r)} density {exact(density)}")
    for gid, x, y, z, r in edits.changed:
        lines.append(f"set atom {int(gid)} x {exact(x)} y {exact(y)} z {exact(z)} diameter {exact(2 * r)} "
                     f"density {exact(density)}")
    if len(edits.deleted):
        lines.append("group pwf_deleted id " + " ".join(str(int(g)) for g in edits.deleted))
        lines.append("delete_atoms group pwf_deleted compress no")
        lines.append("group pwf_deleted delete")
    return "\n".join(lines) + "\n"


def edited_pack(pack: Pack, grains: GrainSet) -> Pack:
    """The pack with the grains a hook returned (the next step's time step follows the smallest radius)."""
    return Pack(grains.position, grains.radius, pack.length_x, pack.length_y, pack.top)
