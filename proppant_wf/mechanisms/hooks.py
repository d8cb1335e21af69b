"""What the solver chain hands a mechanism at each of its hooks, and what it takes back (SI throughout).

The chain calls the hooks in the order it runs (``workflow/pipeline.py``, ``chain/flow/stage.py``):

=====================  ====================================================  ==================================
hook                   when                                                  data
=====================  ====================================================  ==================================
``apply_to_case``      before anything runs                                  the :class:`~proppant_wf.case.Case`
``material``           before anything runs (through ``apply_to_case``)      material properties (dict)
``plate_faces``        before the DEM (and the FE plates) see the faces      :class:`PlateFaces`
``between_increments`` after each closure pressure's hold, before the next   :class:`GrainSet`
``hold_material``      before each DEM step of a case with ``hold:``         materials, :class:`LoadHistory`
``pore_space``         after voxelizing, before the flow solve               :class:`PoreSpaceField`
``permeability``       after the flow solve                                  :class:`Permeability`
=====================  ====================================================  ==================================
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CASE, MATERIAL, PLATE_FACES = "apply_to_case", "material", "plate_faces"
BETWEEN_INCREMENTS, PORE_SPACE, PERMEABILITY = "between_increments", "pore_space", "permeability"
HOLD = "hold_material"  # the materials after a time at closure pressure (creep)
CHAIN_HOOKS = (CASE, MATERIAL, PLATE_FACES, BETWEEN_INCREMENTS, PORE_SPACE, PERMEABILITY, HOLD)
# the solvers themselves are the effect (embedment: the Hertz wall contacts and the FE plates): no hook to call
INTRINSIC = "intrinsic"
FLOW_HOOKS = (PORE_SPACE, PERMEABILITY)  # their parameters key the flow stages (their effect shows only there)


@dataclass(frozen=True)
class GrainSet:
    """The grains after one closure pressure's hold, with the stress inside each (paper Eq. 3, all contacts).

    A hook returns a GrainSet; the chain makes the DEM honour the difference at the start of the next
    increment: grains whose id is gone are deleted, changed radii or positions are set, rows with
    ``grain_id == NEW_GRAIN`` are inserted (LIGGGHTS numbers them).
    """

    grain_id: np.ndarray  # (N,) LIGGGHTS atom ids
    position: np.ndarray  # (N, 3) m
    radius: np.ndarray  # (N,) m
    stress: np.ndarray  # (N, 3, 3) Pa, compression negative (Eq. 3)
    octahedral_shear_stress: np.ndarray  # (N,) Pa (Eq. 4)
    closure_pressure: float  # Pa, of the hold just finished
    proppant: str  # "ceramic", "sand", "custom"
    contact_point: np.ndarray | None = None  # (M, 3) m, where the grains touch each other and the plates
    contact_grains: np.ndarray | None = None  # (M, 2) the ids of the two grains (-1: a plate)

    NEW_GRAIN = -1

    @property
    def count(self) -> int:
        return int(self.grain_id.size)


@dataclass(frozen=True)
class LoadHistory:
    """The closure pressures a DEM step's rock has carried: ``pressures`` (Pa, the seating and the closure
    pressures so far, the current one last), each from ``starts`` (s, ascending) on; ``time`` (s) the time of the
    step, ``hold_time`` (s) how long the current pressure has been held by then (the case's ``hold:``)."""

    pressures: tuple[float, ...]
    starts: tuple[float, ...]
    time: float
    hold_time: float


@dataclass(frozen=True)
class PlateFaces:
    """Heights (m) of the two contact faces above their flat reference planes, on the DEM plate grid's nodes.

    ``x`` (nx,), ``y`` (ny,) span the periodic cell including both ends; ``bottom`` and ``top`` are (nx, ny),
    indexed [x, y], heights along +z (a bump of the bottom face and a dent of the top face both narrow the fracture).
    """

    x: np.ndarray
    y: np.ndarray
    bottom: np.ndarray
    top: np.ndarray

    @property
    def flat(self) -> bool:
        return not (np.any(self.bottom) or np.any(self.top))


@dataclass(frozen=True)
class PoreSpaceField:
    """The voxelized fracture before the flow solve: the solid fraction of each voxel (1 solid, 0 fluid).

    A fraction strictly between 0 and 1 makes the voxel gray: sub-voxel porous material (fines) that both
    flow backends solve as a Brinkman medium (lbmpy's partially saturated cells; a Darcy sink in OpenFOAM).
    Its fraction B stands for a permeability k_s of the voxel's material:
    ``proppant_wf.chain.flow.gray.fraction_for(k_s, voxel)`` gives B for k_s (m^2), ``permeability_for`` back.
    """

    solid_fraction: np.ndarray  # (nx, ny, nz) float in [0, 1]
    voxel: float  # m
    aperture: float  # m, mean gap between the faces
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, the corner of voxel (0, 0, 0); x, y periodic
    grains: GrainSet | None = None  # the grains between the faces, with their stress and contacts
    pack_grains: int = 0  # grains of the initial pack: ids above it are fragments of crushed grains


@dataclass(frozen=True)
class Permeability:
    """The flow solve's result: permeability in the two in-plane directions (m^2, over the flow domain)."""

    kx: float
    ky: float
    porosity: float
    aperture: float  # m
    flow_height: float  # m, the height the permeability is taken over (k * height is the conductivity)
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def k(self) -> float:
        return 0.5 * (self.kx + self.ky)
