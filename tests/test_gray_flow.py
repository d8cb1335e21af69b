"""Gray voxels (sub-voxel fines): lbmpy's partially saturated cells and OpenFOAM's Darcy sink against analytic
Brinkman-Stokes solutions and each other (real lbmpy and simpleFoam runs, grids of at most 32 x 32 x 14).

The continuum problem is in chain/flow/gray.py: Brinkman in gray voxels with the fluid viscosity and the full
drive, Stokes in clear ones, u and mu u' continuous. Measured numbers are printed (``pytest -s``).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("lbmpy")

from proppant_wf.chain.flow import gray  # noqa: E402
from proppant_wf.chain.flow import lbm as flow_lbm  # noqa: E402
from proppant_wf.chain.flow import openfoam as flow_openfoam  # noqa: E402
from proppant_wf.chain.flow import stage as flow_stage  # noqa: E402
from proppant_wf.chain.pore_space.voxelize import solid_mask  # noqa: E402
from proppant_wf.mechanisms import hooks  # noqa: E402
from tests.conftest import small_case  # noqa: E402
from tests.test_flow_openfoam import compressed_monolayer  # noqa: E402
from tests.test_permeability import fake_dem  # noqa: E402

pytestmark = pytest.mark.solver
THREADS = 1  # the machine is shared: one OpenMP thread (as in test_flow_lbm.py)
VOXEL = 2e-5


@pytest.fixture
def needs_openfoam():
    try:
        flow_openfoam.openfoam_environment()
    except flow_openfoam.OpenFOAMNotFoundError as exc:
        pytest.fail(f"{exc} (the tests need the real solver: run scripts/install.sh)")


def layered(clear: int, thickness: int, k_s: float) -> np.ndarray:
    """Fractions of a plane channel (2 x 2 columns): clear layers at both plates, a gray layer between."""
    fraction = np.zeros((2, 2, 2 * clear + thickness))
    fraction[:, :, clear:clear + thickness] = gray.fraction_for_permeability(k_s)
    return fraction


# ---------------------------------------------------------------------------------------------- the relation


def test_the_fraction_and_the_permeability_invert_each_other() -> None:
    for tau in (0.8, 1.5):
        b = np.array([1e-4, 0.1, 0.5, 0.9, 0.999])
        assert gray.fraction_for_permeability(gray.brinkman_permeability(b, tau), tau) == pytest.approx(b, rel=1e-12)
    # below nu/2 a voxel is solid; SI in and out
    assert gray.fraction_for_permeability(0.5 * gray.minimum_permeability()) == 1.0
    assert gray.fraction_for(0.0, VOXEL) == 1.0 and gray.fraction_for(np.inf, VOXEL) == 0.0
    assert gray.permeability_for(gray.fraction_for(3e-10, VOXEL), VOXEL) == pytest.approx(3e-10, rel=1e-12)


@pytest.mark.parametrize("tau", [0.8, 1.5])
@pytest.mark.parametrize("k_s", [30.0, 1.0, 0.2])
def test_a_uniform_gray_medium_has_the_brinkman_permeability(tau: float, k_s: float) -> None:
    """A periodic box of one gray fraction, set from k_s and the viscosity (tau): k = k_s (measured to 1e-9)."""
    b = gray.fraction_for(k_s * VOXEL**2, VOXEL, tau)
    res = flow_lbm.permeability(np.zeros((4, 4, 4), dtype=bool), VOXEL, "x", z_boundary="periodic", tau=tau,
                                threads=THREADS, tolerance=1e-10, check_interval=20, keep_velocity=False,
                                fraction=np.full((4, 4, 4), b))
    err = res.permeability_m2 / (k_s * VOXEL**2) - 1.0
    print(f"\nuniform gray tau={tau} k_s={k_s} voxel^2 (B={b:.5f}): error {err:+.2e}, {res.steps} steps")
    assert res.converged and abs(err) < 0.02


def test_a_gray_slab_across_the_flow_is_darcy_in_series() -> None:
    """A periodic x-slab of 6 gray in 32 voxels along the flow: k = k_s L / L_gray. The drive acts in full on
    gray cells (lbmpy's (1 - B)-scaled force gives 15 times too much flux at k_s = 0.01)."""
    fraction = np.zeros((32, 2, 2))
    fraction[12:18] = gray.fraction_for_permeability(0.5)
    res = flow_lbm.permeability(np.zeros(fraction.shape, dtype=bool), 1.0, "x", z_boundary="periodic",
                                threads=THREADS, tolerance=1e-10, keep_velocity=False, fraction=fraction)
    assert res.permeability_voxel2 == pytest.approx(0.5 * 32 / 6, rel=1e-6)


# ---------------------------------------------------------------------------------------------- channels


@pytest.mark.parametrize("k_s", [3.0, 0.3, 0.2])
def test_a_gray_layer_in_a_plane_channel_matches_brinkman_stokes(k_s: float) -> None:
    """10 clear + 10 gray + 10 clear layers between the plates against gray.layered_channel_permeability:
    measured +0.6 % (k_s = 3), +1.0 % (0.3), +0.7 % (0.2 voxel^2)."""
    fraction = layered(10, 10, k_s)
    res = flow_lbm.permeability(np.zeros(fraction.shape, dtype=bool), VOXEL, "x", threads=THREADS,
                                tolerance=1e-9, keep_velocity=False, fraction=fraction)
    exact = gray.layered_channel_permeability(10 * VOXEL, 10 * VOXEL, k_s * VOXEL**2)
    err = res.permeability_m2 / exact - 1.0
    print(f"\nLB gray layer k_s={k_s} voxel^2: k={res.permeability_voxel2:.5f} voxel^2, analytic "
          f"{exact / VOXEL**2:.5f}, error {err:+.4f}, {res.steps} steps")
    assert res.converged and abs(err) < 0.03


def test_a_fully_solid_fraction_is_a_no_slip_wall(tmp_path) -> None:
    """Fraction 1 in 3 layers at each plate: bounce-back walls, Poiseuille of the 20 layers between (in-process
    and through the stage's files, where those voxels are solid in mask.npy)."""
    h, extra = 20, 3
    fraction = np.zeros((2, 2, h + 2 * extra))
    fraction[:, :, :extra] = fraction[:, :, -extra:] = 1.0
    fraction[:, :, extra + 5] = 0.5  # one gray layer so that the gray kernel runs
    res = flow_lbm.permeability(np.zeros(fraction.shape, dtype=bool), 1.0, "x", threads=THREADS,
                                keep_velocity=False, fraction=np.where(fraction == 0.5, 0.0, fraction))
    assert res.permeability_voxel2 == pytest.approx(h**2 / 12 * h / fraction.shape[2], rel=0.01)
    assert res.porosity == pytest.approx(h / fraction.shape[2])
    # through the file contract: the solid layers are bounce-back voxels, the partial layer is gray
    np.save(tmp_path / "mask.npy", fraction >= 1.0)
    np.save(tmp_path / gray.FRACTION_FILE, fraction)
    (tmp_path / "flow_input.json").write_text(json.dumps({"voxel": 1.0, "directions": ["x"], "threads": THREADS}))
    out = flow_lbm.run_stage(tmp_path)
    assert out["gray"]["gray_voxels"] == 4 and out["porosity"] == pytest.approx(h / fraction.shape[2])
    assert out["kx_voxel2"] < res.permeability_voxel2  # the gray layer slows the flow
    fraction[0, 0, 0] = 0.5  # a partial voxel where mask.npy is solid: refused
    np.save(tmp_path / gray.FRACTION_FILE, fraction)
    with pytest.raises(flow_lbm.FlowInputError, match="solid voxels of mask.npy"):
        flow_lbm.run_stage(tmp_path)


def test_a_pore_space_without_partial_voxels_runs_the_plain_kernels() -> None:
    mask = np.zeros((2, 2, 12), dtype=bool)
    fraction = np.zeros(mask.shape)
    fraction[:, :, :2] = 1.0
    solver = flow_lbm.LBMFlowSolver(mask, 1.0, flow_lbm.FlowSettings(threads=THREADS), fraction=fraction)
    assert solver.fraction is None and solver.mask[:, :, :2].all()
    plain = flow_lbm.LBMFlowSolver(fraction >= 1.0, 1.0, flow_lbm.FlowSettings(threads=THREADS))
    assert solver.kernels is plain.kernels
    assert solver.run("x").permeability_voxel2 == plain.run("x").permeability_voxel2


def test_the_aa_gray_kernels_equal_the_two_array_pull_kernel() -> None:
    """lbmpy's PSM in the in-place AA kernels against its two-array pull kernel, same collision, 200 steps from
    rest on a sphere with random gray voxels beside it: the same Darcy velocity to roundoff."""
    import pystencils as ps
    from lbmpy.boundaries import NoSlip
    from lbmpy.boundaries.boundaryhandling import LatticeBoltzmannBoundaryHandling

    mask = solid_mask(np.array([[8.0, 8.0, 6.0]]), np.array([4.5]), 16, 16, 1.0, 0.0, 12)
    fraction = np.zeros(mask.shape)
    fraction[:, :8, 3:9] = np.random.default_rng(1).uniform(0.05, 0.95, (16, 8, 6))
    fraction[mask] = 0.0
    settings = flow_lbm.FlowSettings(threads=THREADS, tolerance=1e-300, force=1e-6, max_steps=200, check_interval=100)
    solver = flow_lbm.LBMFlowSolver(mask, 1.0, settings, fraction=fraction)
    settings = solver.settings  # with the gray cells' relaxation time
    assert settings.tau == gray.DEFAULT_TAU
    aa = solver.run("x", keep_velocity=False)
    kernel = flow_lbm._build_gray_kernel("float64", "cpu", THREADS, flow_lbm.cpu_vector_target(), "pull")[0]
    dh = ps.create_data_handling(mask.shape, periodicity=(True, True, False), default_ghost_layers=1)
    for name in ("pdfs", "pdfs_tmp"):
        dh.add_array(name, values_per_cell=19, layout="fzyx", alignment=64)
        dh.fill(name, 0.0, ghost_layers=True)
    dh.add_array("fraction", values_per_cell=1, layout="fzyx", alignment=64)
    dh.cpu_arrays["fraction"][...] = np.pad(fraction, 1, mode="wrap").reshape(dh.cpu_arrays["fraction"].shape)
    walls = np.pad(np.pad(mask, ((1, 1), (1, 1), (0, 0)), mode="wrap"), ((0, 0), (0, 0), (1, 1)), constant_values=True)
    bounce = LatticeBoltzmannBoundaryHandling(kernel.method, dh, "pdfs", name="noslip", streaming_pattern="pull")
    bounce.set_boundary(NoSlip(), mask_callback=lambda x, y, z: walls[tuple(np.floor(c + 0.5).astype(int)
                                                                             for c in (x, y, z))])
    sync = dh.synchronization_function(["pdfs"])
    params = {"omega_e": settings.omega_even, "omega_o": settings.omega_odd, "drive_x": 1e-6, "drive_y": 0.0,
              "drive_z": 0.0}
    for _ in range(200):
        sync()
        bounce()
        dh.run_kernel(kernel, **params)
        dh.swap("pdfs", "pdfs_tmp")
    # stream-collide leaves post-collision PDFs: u = (j + j*)/2 with j* = (1 - B) j + (1 - B/2) F
    post = np.tensordot(dh.cpu_arrays["pdfs"][1:-1, 1:-1, 1:-1], np.array(kernel.method.stencil)[:, 0], axes=1)
    pre = (post - gray.force_factor(fraction) * 1e-6) / (1.0 - fraction)
    velocity = np.where(mask, 0.0, 0.5 * (pre + post))
    assert aa.mean_velocity_lattice == pytest.approx(velocity.mean(), rel=1e-12)


# ---------------------------------------------------------------------------------------------- OpenFOAM


@pytest.mark.parametrize("k_s", [3.0, 0.2])
def test_openfoam_solves_the_same_gray_medium(k_s: float, needs_openfoam) -> None:
    """Uniform gray box: k = k_s to the solver tolerance; the gray-layer channel against the same analytic
    solution (measured +0.5 % at k_s = 3, +1.3 % at 0.2; the clear cells beside gray ones carry the interface
    shear that cell-centred sinks miss, gray.interface_sink: without it +15 % for dense gray)."""
    b = gray.fraction_for_permeability(k_s)
    box = flow_openfoam.permeability(np.zeros((4, 4, 4), dtype=bool), VOXEL, "x", z_boundary="periodic",
                                     processes=1, fraction=np.full((4, 4, 4), b))
    assert box.permeability_voxel2 == pytest.approx(k_s, rel=1e-4)
    fraction = layered(10, 10, k_s)
    res = flow_openfoam.permeability(np.zeros(fraction.shape, dtype=bool), VOXEL, "x", processes=1,
                                     fraction=fraction)
    exact = gray.layered_channel_permeability(10 * VOXEL, 10 * VOXEL, k_s * VOXEL**2)
    err = res.permeability_m2 / exact - 1.0
    print(f"\nOpenFOAM gray layer k_s={k_s}: error {err:+.4f}, {res.steps} iterations")
    assert res.converged and abs(err) < 0.03


def test_lattice_boltzmann_and_openfoam_agree_on_a_gray_pack(needs_openfoam) -> None:
    """Four grains between the plates, fines of k_s = 2 and 0.5 voxel^2 in the 2 voxels around the grains in the
    lower half (29 % of the pore space): measured OpenFOAM/LB - 1 = +3.0 % (+4.7 % without the fines)."""
    mask = compressed_monolayer(n=32, nz=14, radius=7.5, count=4)
    from scipy import ndimage

    fines = (~mask) & (ndimage.distance_transform_edt(~mask) <= 2.0)
    fines[:, :, 7:] = False
    fraction = np.zeros(mask.shape)
    fraction[fines] = gray.fraction_for_permeability(np.array([2.0, 0.5]))[np.arange(fines.sum()) % 2]
    lb = flow_lbm.permeability(mask, VOXEL, "x", threads=THREADS, keep_velocity=False, fraction=fraction)
    of = flow_openfoam.permeability(mask, VOXEL, "x", processes=1, fraction=fraction)
    diff = of.permeability_m2 / lb.permeability_m2 - 1.0
    print(f"\ngray pack: LB k={lb.permeability_voxel2:.5f} ({lb.steps} steps, {lb.wall_s:.1f} s), OpenFOAM "
          f"{of.permeability_voxel2:.5f} ({of.steps} iterations, {of.wall_s:.1f} s), OpenFOAM/LB - 1 = {diff:+.4f}")
    assert lb.converged and of.converged
    assert abs(diff) < 0.05


# ---------------------------------------------------------------------------------------------- the stage


class _Fines:
    """A pore_space hook: the fluid voxels of the lowest two layers hold fines of 1 voxel^2."""

    name = "test_fines"

    def pore_space(self, pores: hooks.PoreSpaceField, params: dict) -> hooks.PoreSpaceField:
        fraction = np.array(pores.solid_fraction)
        low = fraction[:, :, :2]
        low[low < 1.0] = gray.fraction_for(pores.voxel**2, pores.voxel)
        return hooks.PoreSpaceField(fraction, pores.voxel, pores.aperture)


def test_the_flow_stage_hands_gray_voxels_to_both_backends(tmp_path, needs_openfoam) -> None:
    """A hook's partial fractions: solid_fraction.npy beside mask.npy (and in each backend's folder), both
    backends solve the gray medium, flow.json counts the gray voxels and their volume."""
    box = fake_dem(tmp_path / "dem.npz")
    case = small_case(plates={"length_x": f"{box * 1e3} mm", "length_y": f"{box * 1e3} mm"},
                      flow={"backend": "both", "voxel": "0.04 mm", "directions": ["x"]})
    out = flow_stage.run_flow(tmp_path, case, tmp_path / "dem.npz",
                              hooked=flow_stage.FlowHooks(pore_space=[(_Fines(), {})]))
    fraction = np.load(tmp_path / gray.FRACTION_FILE)
    mask = np.load(tmp_path / "mask.npy")
    partial = (fraction > 0) & (fraction < 1)
    assert np.array_equal(mask, fraction >= 1.0) and partial[:, :, :2].any() and not partial[:, :, 2:].any()
    assert out["gray_voxels"] == int(partial.sum())
    assert out["gray_volume"] == pytest.approx(fraction[partial].sum() * out["voxel"] ** 3)
    for backend in ("lbm", "openfoam"):
        assert np.array_equal(np.load(tmp_path / backend / gray.FRACTION_FILE), fraction)
        result = json.loads((tmp_path / backend / "flow_output.json").read_text())
        assert result["gray"]["gray_voxels"] == out["gray_voxels"]
    assert out["backends"]["lbm"]["converged"] and out["backends"]["openfoam"]["converged"]
    # the same stage without the hook: no fraction file is left behind, and the fines lowered k
    plain = flow_stage.run_flow(tmp_path, case, tmp_path / "dem.npz")
    assert not (tmp_path / gray.FRACTION_FILE).exists() and not (tmp_path / "lbm" / gray.FRACTION_FILE).exists()
    assert plain["gray_voxels"] == 0 and plain["k"] > out["k"]
    print(f"\nstage at 12 voxels per grain: OpenFOAM/LB - 1 = {out['backend_difference']:+.4f} with fines, "
          f"{plain['backend_difference']:+.4f} without; fines lower k by {1 - out['k'] / plain['k']:.3f}")
    # this coarse grid is for the file contract; the backends' agreement is the gray-pack test's
    assert abs(out["backend_difference"]) < 0.1
