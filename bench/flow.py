"""Benchmark of the flow stage, as ratios measured in one run on this machine.

    .venv/bin/python bench/flow.py [--size 500] [--steps 200] [--converge-size 150]

1. Memory-bandwidth bound: a single-pass STREAM triad (a = b + s c, float64, 2.9 GB working set, a pystencils
   kernel with OpenMP on every core and the LB kernels' SIMD target; STREAM counting, 24 B per iteration, no
   write-allocate); D3Q19 moves 19 x 2 values of 8 B per node update (304 B, counted the same way), so the
   bound is bandwidth / 304 B (float64).
2. Lattice-Boltzmann full-step throughput (MLUPS, boundary handling included) on a paper-scale monolayer pack
   (size x size x ~35 voxels at 0.02 mm), against that bound: the fused bounce-back (today's) and the
   index-list one (``bounce_back="links"``, the former), each twice in the order links, fused, fused, links,
   the best of each; the converged k of both on the smaller pack of part 3.
3. Time to a converged k on a smaller pack: LB against OpenFOAM (same mask), and the warm start at the next
   closure pressure (the same pack 2 % thinner) against a cold start, in steps.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from proppant_wf import case as case_mod
from proppant_wf.chain import pack as packing
from proppant_wf.chain.flow import lbm as flow_lbm
from proppant_wf.chain.flow import openfoam as flow_openfoam
from proppant_wf.chain.pore_space import voxelize

BYTES_PER_UPDATE = {"float64": 19 * 2 * 8, "float32": 19 * 2 * 4}


def bandwidth(total_bytes: float = 2.9e9, threads: int | None = None, repeats: int = 8) -> float:
    """Sustained memory bandwidth (B/s): a single-pass STREAM triad ``a[i] = b[i] + s * c[i]`` on all cores.

    The triad is a pystencils kernel (float64, OpenMP on ``threads`` cores, the same explicit SIMD target and
    compiler as the LB kernels) over three arrays of ``total_bytes`` together, far beyond the caches. Counting
    follows STREAM: 24 B per iteration (read b and c, write a); the write-allocate read of ``a`` that the
    hardware also does is NOT counted. The D3Q19 bound uses the same convention: 19 values read and 19
    written per node update, 304 B in float64 (152 B in float32), no write-allocate counted. Best of
    ``repeats`` (STREAM convention; the first pass also faults the pages in).
    """
    import pystencils as ps

    threads = threads or flow_lbm._default_threads()
    vector = flow_lbm.cpu_vector_target()
    config = flow_lbm.cpu_kernel_config("float64", threads, vector)  # the LB kernels' own CPU set-up
    fa, fb, fc = ps.fields("a, b, c: float64[1D]", layout="c")
    s = ps.TypedSymbol("s", "float64")
    triad = ps.create_kernel([ps.Assignment(fa.center, fb.center + s * fc.center)], config).compile()
    n = int(total_bytes / 24)
    a = np.zeros(n)
    b = np.random.default_rng(0).random(n)
    c = np.random.default_rng(1).random(n)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        triad(a=a, b=b, c=c, s=3.0)
        best = min(best, time.perf_counter() - t)
    if not np.allclose(a[:1000], b[:1000] + 3.0 * c[:1000]):
        raise RuntimeError("triad kernel gave a wrong result")
    return 24.0 * n / best


def step_profile(solver: flow_lbm.LBMFlowSolver, pairs: int = 5) -> dict[str, float]:
    """Seconds per step of each part of the LB step (periodic ghost sync, bounce-back, the odd and the even
    AA stream-collide kernel), timed one call at a time; the median over ``pairs`` step pairs (robust to
    other jobs). Sync and bounce-back run once per step, each kernel once per pair."""
    s = solver.settings
    force = solver.auto_force()
    calls = solver._build_calls({"omega_e": s.omega_even, "omega_o": s.omega_odd,
                                 "F_x": force, "F_y": 0.0, "F_z": 0.0})
    times: dict[str, list[float]] = {}
    for _ in range(pairs):
        kernels = 0
        for part, func, kwargs in calls:
            name = part
            if part == "stream-collide":
                name = "stream-collide odd" if kernels == 0 else "stream-collide even"
                kernels += 1
            t = time.perf_counter()
            func(**kwargs)
            times.setdefault(name, []).append(time.perf_counter() - t)
    return {name: float(np.median(v)) for name, v in times.items()}


def monolayer_mask(size: int, voxel: float, squeeze: float = 1.0) -> np.ndarray:
    """A 20/40 ceramic monolayer of size x size voxels, grains resting on the bottom face (the first DEM seed
    from 1 up whose random start packs; the same pack for every ``squeeze``)."""
    length = f"{size * voxel * 1e3} mm"
    for seed in range(1, 9):  # a dense random start occasionally jams: take the first seed that packs
        c = case_mod.from_dict({"plates": {"length_x": length, "length_y": length}, "dem": {"seed": seed}})
        try:
            p = packing.build(c)
            break
        except RuntimeError:
            if seed == 8:
                raise
    top = p.top * 0.92 * squeeze  # pressed: the tallest grains cut by the top face
    centers = p.centers.copy()
    centers[:, 2] *= 0.92 * squeeze
    return voxelize.solid_mask(centers, p.radii, p.length_x, p.length_y, voxel, 0.0, top)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=500)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--converge-size", type=int, default=150)
    parser.add_argument("--dtype", default="float64", choices=("float64", "float32"))
    args = parser.parse_args()
    voxel = 0.02e-3

    bw = bandwidth()
    bound = bw / BYTES_PER_UPDATE[args.dtype] / 1e6
    print(f"bandwidth (triad, {flow_lbm._default_threads()} threads): {bw / 1e9:.1f} GB/s -> D3Q19 {args.dtype} bound "
          f"{bound:.0f} MLUPS")

    mask = monolayer_mask(args.size, voxel)
    bw_after = 0.0
    best: dict[str, float] = {}
    for mode in ("links", "fused", "fused", "links"):  # ABBA: both see the same drift of the machine state
        settings = flow_lbm.FlowSettings(dtype=args.dtype, max_steps=args.steps, tolerance=1e-30,
                                         check_interval=args.steps, bounce_back=mode)
        t = time.perf_counter()
        solver = flow_lbm.LBMFlowSolver(mask, voxel, settings)
        result = solver.run("x", keep_velocity=False)
        print(f"LB full step, bounce-back {mode}, on {mask.shape} (porosity {voxelize.porosity(mask):.2f}): "
              f"{result.mlups:.1f} MLUPS = {result.mlups / bound:.2f} of the bound (setup {result.setup_s:.1f} s, "
              f"run {time.perf_counter() - t:.1f} s)")
        if mode not in best:
            parts = step_profile(solver)
            print("  per step: " + ", ".join(f"{name} {1e3 * sec:.0f} ms "
                                             f"({solver.n_cells / sec / 1e6:.0f} MLUPS alone)"
                                             for name, sec in parts.items()))
        best[mode] = max(best.get(mode, 0.0), result.mlups)
        del solver
        if not bw_after:
            bw_after = bandwidth()
    bw_end = bandwidth()
    top = max(bw, bw_after, bw_end) / BYTES_PER_UPDATE[args.dtype] / 1e6
    print(f"bandwidth during the runs: {bw_after / 1e9:.1f} and {bw_end / 1e9:.1f} GB/s; against the highest "
          f"bound ({top:.0f} MLUPS): links {best['links'] / top:.2f}, fused {best['fused'] / top:.2f} "
          f"(fused / links {best['fused'] / best['links']:.2f})")

    small = monolayer_mask(args.converge_size, voxel)
    lb = flow_lbm.permeability(small, voxel, "x")
    links = flow_lbm.permeability(small, voxel, "x", settings=flow_lbm.FlowSettings(bounce_back="links"),
                                  keep_velocity=False)
    print(f"converged k, fused against links bounce-back: {lb.permeability_m2:.6g} vs {links.permeability_m2:.6g} "
          f"m2 ({lb.permeability_m2 / links.permeability_m2 - 1:+.1e}), {lb.steps} vs {links.steps} steps")
    of = flow_openfoam.permeability(small, voxel, "x")
    print(f"converged k on {small.shape}: LB {lb.permeability_m2:.4g} m2 in {lb.wall_s + lb.setup_s:.1f} s "
          f"({lb.steps} steps), OpenFOAM {of.permeability_m2:.4g} m2 in {of.wall_s:.1f} s; "
          f"time ratio LB/OpenFOAM {(lb.wall_s + lb.setup_s) / of.wall_s:.2f}, k difference "
          f"{of.permeability_m2 / lb.permeability_m2 - 1:+.2%}")

    thinner = monolayer_mask(args.converge_size, voxel, squeeze=0.98)
    cold = flow_lbm.permeability(thinner, voxel, "x", keep_velocity=False)
    # the stage's own warm start: save the converged field, load it onto the new (smaller) grid
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        saved = Path(tmp) / "velocity_x.npz"
        flow_lbm.save_velocity(saved, lb, small)
        solver = flow_lbm.LBMFlowSolver(thinner, voxel, flow_lbm.FlowSettings())
        velocity, density = flow_lbm.load_warm_start(saved, thinner, solver.settings, solver.auto_force())
        warm = solver.run("x", initial_velocity=velocity, initial_density=density, keep_velocity=False)
    print(f"warm start at the next pressure: {warm.steps} steps against {cold.steps} cold "
          f"(ratio {warm.steps / cold.steps:.2f}); k {warm.permeability_m2:.6g} vs {cold.permeability_m2:.6g} "
          f"({warm.permeability_m2 / cold.permeability_m2 - 1:+.1e})")


if __name__ == "__main__":
    main()
