"""The grain set between load increments: read from a DEM step with each grain's stress (paper Eq. 3), and
the edits a mechanism makes to it, turned into LIGGGHTS commands for the next step (``edits.in``).

A :meth:`~proppant_wf.mechanisms.Mechanism.between_increments` hook gets the :class:`GrainSet` after each
closure pressure's hold and returns the set it wants; :func:`grain_edits` is the difference, which the next
DEM step applies right after its restart (``run 0``, then ``include edits.in``): grains created first (so
that LIGGGHTS never reuses a deleted id), then sizes and positions set, then grains deleted, then the created
grains grown to size.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from proppant_wf.case import Case
from proppant_wf.case.units import exact
from proppant_wf.chain.dem import GRAIN_TYPE, SizeClasses
from proppant_wf.chain.pack import Pack
from proppant_wf.mechanisms.hooks import GrainSet
from proppant_wf.physics.fragments import FRAGMENT_SCALE
from proppant_wf.physics.grain_stress import grain_stress, octahedral_shear_stress

EDITS_FILE = "edits.in"


def grain_set(dem_npz: Path, case: Case, branch: str = "radius") -> GrainSet:
    """The grains of a finished DEM step with the stress inside each from all its contacts (Eq. 3; ``branch``:
    see :func:`~proppant_wf.physics.grain_stress.grain_stress`)."""
    with np.load(dem_npz) as d:
        ids, position, radius = d["grain_id"], d["position"], d["radius"]
        stress = grain_stress(ids, position, radius, wall_grain=d["wall_contact_grain"],
                              wall_point=d["wall_contact_point"], wall_force=d["wall_contact_force"],
                              pair_ids=d["pair_contact_ids"][:, :2], pair_force=d["pair_contact_force"],
                              box_x=case.plates.length_x, box_y=case.plates.length_y, branch=branch)
        pressure = float(d["closure_pressure"])
        points, pairs = _contacts(d, case)
    return GrainSet(ids.copy(), position.copy(), radius.copy(), stress, octahedral_shear_stress(stress), pressure,
                    case.proppant.name, points, pairs)


def _contacts(d, case: Case) -> tuple[np.ndarray, np.ndarray]:
    """Every contact's point (M, 3) and its two grains' ids (M, 2; -1 for a plate): the plate contacts' own
    points, and the grain pairs' where their surfaces meet (R1/(R1+R2) along the line of centres)."""
    ids, position, radius = d["grain_id"], d["position"], d["radius"]
    row = {int(g): i for i, g in enumerate(ids)}
    wall = np.column_stack([d["wall_contact_grain"], np.full(len(d["wall_contact_grain"]), -1)])
    pair_ids = d["pair_contact_ids"][:, :2].astype(np.int64)
    first = np.array([row[int(g)] for g in pair_ids[:, 0]], dtype=int)
    second = np.array([row[int(g)] for g in pair_ids[:, 1]], dtype=int)
    sep = position[second] - position[first]
    for axis, length in ((0, case.plates.length_x), (1, case.plates.length_y)):
        sep[:, axis] -= length * np.round(sep[:, axis] / length)
    share = (radius[first] / (radius[first] + radius[second]))[:, None] if len(first) else np.zeros((0, 1))
    points = np.vstack([np.asarray(d["wall_contact_point"], float).reshape(-1, 3),
                        (position[first] + share * sep).reshape(-1, 3)])
    return points, np.vstack([wall.reshape(-1, 2), pair_ids.reshape(-1, 2)]).astype(np.int64)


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


GROW_FROM = 1.0 / FRAGMENT_SCALE  # created grains start this small (crushing fragments: exactly unscaled)
GROW_STAGES, GROW_STEPS = 10, 500  # then grow to full size in GROW_STAGES runs of GROW_STEPS steps


def edits_deck(edits: GrainEdits, density: float, classes: SizeClasses | None = None) -> str:
    """LIGGGHTS commands that apply ``edits`` (``density``: the DEM's grain density, kg/m^3; ``classes``: the atom
    type of a created or resized grain by its full radius, chain/dem.py's size classes; None: type 1).

    Created grains are inserted at ``GROW_FROM`` of their radius (fragments then sit inside their parent
    without overlaps) and grown in ``GROW_STAGES`` runs under a viscous drag whose time scale is one run:
    inserted at full size they would overlap and fly off (../shared/notes/solvers.md, "Crushing").
    """
    lines = [f"# {len(edits.created)} created, {len(edits.changed)} changed, {len(edits.deleted)} deleted"]
    new_ids = edits.first_new_id + np.arange(len(edits.created))
    def kind(r: float) -> int:  # paper_linear: the springs of a grain are those of its size class
        return GRAIN_TYPE if classes is None else int(classes.type_of(r))

    for gid, (x, y, z, r) in zip(new_ids, edits.created, strict=True):
        lines.append(f"create_atoms {kind(r)} single {exact(x)} {exact(y)} {exact(z)} units box remap yes")
        lines.append(f"set atom {gid} diameter {exact(2 * r * GROW_FROM)} density {exact(density)}")
    for gid, x, y, z, r in edits.changed:
        retype = "" if classes is None or classes.count == 1 else f"type {kind(r)} "
        lines.append(f"set atom {int(gid)} {retype}x {exact(x)} y {exact(y)} z {exact(z)} diameter {exact(2 * r)} "
                     f"density {exact(density)}")
    if len(edits.deleted):
        lines.append("group pwf_deleted id " + " ".join(str(int(g)) for g in edits.deleted))
        lines.append("delete_atoms group pwf_deleted compress no")
        lines.append("group pwf_deleted delete")
    if len(edits.created):
        lines += _growth(new_ids, edits.created[:, 3], density)
    return "\n".join(lines) + "\n"


def _growth(ids: np.ndarray, radii: np.ndarray, density: float) -> list[str]:
    """Grow the created grains from ``GROW_FROM`` of their radius to full size, with drag while they do.

    The top plate stands still meanwhile (its servo stopped): a crushed grain no longer carries its load, and a
    servo running on would drive the plate onto the growing fragments, pressing them through a soft plate.
    """
    mass = density * 4.0 / 3.0 * np.pi * float(np.mean(radii**3))
    lines = [f"group pwf_new id {ids[0]}:{ids[-1]}",
             f"variable pwf_drag equal {exact(mass)}/({GROW_STEPS}*dt)",
             "fix pwf_grow_drag pwf_new viscous ${pwf_drag}",
             "fix_modify ${pwf_servo} servo/integrate stop"]
    for stage in range(1, GROW_STAGES + 1):
        scale = GROW_FROM + (1.0 - GROW_FROM) * stage / GROW_STAGES
        lines += [f"set atom {gid} diameter {exact(2 * r * scale)} density {exact(density)}"
                  for gid, r in zip(ids, radii, strict=True)]
        lines.append(f"run {GROW_STEPS}")
    return lines + ["fix_modify ${pwf_servo} servo/integrate start", "unfix pwf_grow_drag", "group pwf_new delete",
                    "variable pwf_drag delete"]


def edited_pack(pack: Pack, grains: GrainSet) -> Pack:
    """The pack with the grains a hook returned (the next step's time step follows the smallest radius)."""
    return Pack(grains.position, grains.radius, pack.length_x, pack.length_y, pack.top)
