"""Mechanisms in the solver chain: declared hooks, refusal of what the chain cannot run, and a test-only
plugin (tests/plugins, found through the entry-point group) that changes the chain's result at each hook."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import yaml

from proppant_wf import mechanisms as mech_mod
from proppant_wf.mechanisms import Mechanism, hooks
from tests.conftest import TINY_RUN

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = Path(__file__).resolve().parent / "plugins"
TINY = TINY_RUN | {"name": "hooks"}  # a 2.4 mm monolayer between rigid plates, LB at 0.04 mm


def pwf(*args: str, plugins: bool = True, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if plugins:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(PLUGINS), env.get("PYTHONPATH")) if p)
    return subprocess.run([sys.executable, "-m", "proppant_wf.cli", *args], capture_output=True, text=True, env=env,
                          cwd=cwd)


def write_case(folder: Path, name: str, **sections) -> Path:
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(TINY | {"name": name} | sections))
    return path


def table(out: Path) -> dict[str, np.ndarray]:
    header, *rows = (out / "results.csv").read_text().splitlines()
    cols = header.split(",")
    numeric = [c for c in cols if c not in ("quasi_static", "coupling_converged")]
    return {c: np.array([float(r.split(",")[cols.index(c)]) for r in rows]) for c in numeric}


def dem_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if "] dem " in ln and ("cached" in ln or " s  " in ln)]


# -- declarations ---------------------------------------------------------------------------------------

def test_a_declared_hook_must_be_implemented_and_an_implemented_one_declared():
    with pytest.raises(TypeError, match="declares"):
        type("Liar", (Mechanism,), {"name": "liar", "chain_hooks": (hooks.PORE_SPACE,)})
    with pytest.raises(TypeError, match="without declaring"):
        type("Hidden", (Mechanism,), {"name": "hidden", "permeability": lambda self, k, p: k})
    with pytest.raises(TypeError, match="unknown hook"):
        type("Typo", (Mechanism,), {"name": "typo", "chain_hooks": ("pore_spaces",)})


def test_in_solver_chain_follows_the_declared_hooks():
    reg = mech_mod.registry()
    assert mech_mod.in_solver_chain(reg["embedment"]) and reg["embedment"].chain_hooks == (hooks.INTRINSIC,)
    assert mech_mod.in_solver_chain(reg["softening"]) and hooks.MATERIAL in reg["softening"].chain_hooks
    assert reg["crushing"].chain_hooks == (hooks.BETWEEN_INCREMENTS,)
    assert reg["fines"].chain_hooks == (hooks.PORE_SPACE,)
    assert reg["creep"].chain_hooks == (hooks.HOLD,)
    assert reg["roughness"].chain_hooks == (hooks.PLATE_FACES, hooks.CASE)
    assert reg["plasticity"].chain_hooks == (hooks.CASE,)  # plastic FE plates (chain/rock_plastic.py)


def test_the_plugin_group_brings_the_test_mechanisms():
    code = ("from proppant_wf import mechanisms as m; r = m.registry(); "
            "print(sorted(n for n in r if n.startswith('test_')), [r[n].chain_hooks for n in sorted(r) "
            "if n.startswith('test_')])")
    env = dict(os.environ, PYTHONPATH=str(PLUGINS))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert "'test_bump', 'test_clog', 'test_fast_only', 'test_scale', 'test_shrink'" in out
    assert "('plate_faces',)" in out and "()" in out


# -- refusal ----------------------------------------------------------------------------------------------

def test_check_accepts_the_rough_shale_case_on_coupled_plates_without_a_note():
    proc = pwf("check", "cases/ceramic_monolayer_shale_rough.yaml", plugins=False)
    assert proc.returncode == 0 and "valid case" in proc.stdout
    assert "note:" not in proc.stderr  # rough faces run on the coupled FE plates (tests/test_rough_coupled.py)


def test_a_plugin_without_chain_hooks_is_refused_too(tmp_path):
    proc = pwf("run", str(write_case(tmp_path, "fast_only", mechanisms={"test_fast_only": {}})),
               "--out", str(tmp_path / "out"))
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "mechanisms.test_fast_only: not in the solver chain yet" in proc.stderr


def test_plate_faces_with_coupled_fe_plates_are_accepted(tmp_path):
    proc = pwf("check", str(write_case(tmp_path, "coupled_bump", coupling={"enabled": True},
                                       mechanisms={"test_bump": {}})))
    assert proc.returncode == 0 and "note:" not in proc.stderr, proc.stderr


# -- the chain through each hook (real LIGGGHTS and lbmpy) --------------------------------------------------

@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    root = tmp_path_factory.mktemp("hooks")
    write_case(root, "base")
    proc = pwf("run", "base.yaml", cwd=root)  # the default --out: runs/base, relative to the working folder
    assert proc.returncode == 0, proc.stderr
    return root, table(root / "runs" / "base")


def run_with(baseline, name: str, mechanisms: dict, *extra: str) -> tuple[dict[str, np.ndarray], str, Path]:
    root, _ = baseline
    out = root / "runs" / "base"  # the baseline's run directory: its stages are the cache
    proc = pwf("run", str(write_case(root, name, mechanisms=mechanisms)), "--out", str(out), *extra)
    assert proc.returncode == 0, proc.stderr
    return table(out), proc.stderr, out


@pytest.mark.solver
def test_the_lb_warm_starts_with_the_default_relative_run_directory(baseline):
    """The previous pressure's field is found from a run directory given relative to the working folder."""
    root, _ = baseline
    (second,) = (root / "runs" / "base" / "stages").glob("flow-p2-*")
    directions = json.loads((second / "lbm" / "flow_output.json").read_text())["directions"]
    assert directions and all(d["warm_start"] for d in directions.values())


@pytest.mark.solver
def test_fast_only_mechanism_ignored_on_request_runs_the_same_chain_and_says_so(baseline):
    got, stderr, out = run_with(baseline, "base", {"test_fast_only": {}}, "--fast-only-mechanisms", "ignore")
    assert all("cached" in ln for ln in dem_lines(stderr))  # exactly the chain without it
    assert np.array_equal(got["conductivity_mD_ft"], baseline[1]["conductivity_mD_ft"])
    record = json.loads((out / "mechanisms.json").read_text())
    assert record["left_out"] == ["test_fast_only"] and "embedment" in record["applied"]
    with h5py.File(out / "results.h5") as h5:
        assert json.loads(h5.attrs["mechanisms"])["left_out"] == ["test_fast_only"]
    assert "left out (fast model only, --fast-only-mechanisms ignore): test_fast_only" in stderr


@pytest.mark.solver
def test_permeability_hook_scales_the_conductivity_and_reruns_only_the_flow(baseline):
    got, stderr, _ = run_with(baseline, "scaled", {"test_scale": {"factor": 0.5}})
    assert all("cached" in ln for ln in dem_lines(stderr))
    # the CSV keeps 6 significant digits
    np.testing.assert_allclose(got["conductivity_mD_ft"], 0.5 * baseline[1]["conductivity_mD_ft"], rtol=5e-6)
    np.testing.assert_allclose(got["kx_um2"], 0.5 * baseline[1]["kx_um2"], rtol=5e-6)
    got2, stderr2, _ = run_with(baseline, "scaled", {"test_scale": {"factor": 0.25}})
    assert all("cached" in ln for ln in dem_lines(stderr2)) and stderr2.count("flow p") and "flow p1" in stderr2
    np.testing.assert_allclose(got2["conductivity_mD_ft"], 0.25 * baseline[1]["conductivity_mD_ft"], rtol=5e-6)


@pytest.mark.solver
def test_pore_space_hook_clogs_the_pores_and_lowers_k(baseline):
    got, stderr, _ = run_with(baseline, "clogged", {"test_clog": {"layers": 2}})
    assert all("cached" in ln for ln in dem_lines(stderr))
    assert np.all(got["kx_um2"] < 0.95 * baseline[1]["kx_um2"])
    assert np.array_equal(got["width_mm"], baseline[1]["width_mm"])


@pytest.mark.solver
def test_between_increments_hook_edits_the_grains_in_the_running_dem(baseline):
    shrink = {"test_shrink": {"max_radius": "0.35 mm", "min_radius": "0.33 mm"}}
    got, stderr, out = run_with(baseline, "shrunk", shrink)
    lines = dem_lines(stderr)
    assert "cached" in lines[0] and not any("cached" in ln for ln in lines[1:])  # seating is before the hook
    # the edits act at once: the DEM holds again at the seating pressure, then the hook has nothing left to do
    assert "round 1 after grain edits" in lines[1] and sum("round" in ln for ln in lines) == 1
    assert "deleted" in stderr and len(lines) == 4
    assert np.all(got["width_mm"] < baseline[1]["width_mm"] - 0.02)  # no grain over 0.7 mm across now
    # the run folder holds the baseline's dem-p2 too: this run's is the newest
    with np.load(sorted(out.glob("stages/dem-p2-*/dem.npz"), key=lambda p: p.stat().st_mtime)[-1]) as d:
        assert d["radius"].max() <= 0.35e-3 and d["radius"].min() >= 0.33e-3


@pytest.mark.solver
def test_plate_faces_hook_shapes_the_dem_plates_and_the_pore_space(baseline):
    got, stderr, out = run_with(baseline, "bumped", {"test_bump": {"amplitude": "40 um"}})
    assert not any("cached" in ln for ln in dem_lines(stderr))
    assert not np.array_equal(got["width_mm"], baseline[1]["width_mm"])
    faces = sorted(out.glob("stages/flow-p1-*/faces.npz"), key=lambda p: p.stat().st_mtime)[-1]
    with np.load(faces) as f:
        assert 30e-6 < np.ptp(f["bottom"]) / 2 < 41e-6 and np.ptp(f["top"]) == 0.0
