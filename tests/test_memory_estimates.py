"""Issue 17 item 14: the memory each piece of work checks against the budget before it
allocates is within 25% of the peak resident memory it then takes, route by route; and a
budget below that figure refuses, with the typed error, before the big buffers exist.

The figures are the library's own: ``_core.fit_bytes`` (what ``shrs.fit`` passes to
``_core.check_memory``; with ``nu_rule`` the ν search's), ``shrs._quality.report_bytes``
and ``shrs._spherical_map.map_bytes``. Each case runs in a fresh interpreter, which reports
its high-water mark (``VmHWM``) after the work minus the resident size just before it (after the imports, a tiny
warm-up of the same work for the lazy imports and caches, and the input arrays). The sizes
make the work's own memory 60-300 MiB, far above what an interpreter's peak wobbles by,
in a few seconds each."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import json, resource, sys
import numpy as np
import shrs
from shrs import _core

spec = json.loads(sys.argv[1])
kind = spec["kind"]


def fibonacci_points(n):
    i = np.arange(n) + 0.5
    theta = np.arccos(1 - 2 * i / n)
    phi = np.mod(np.pi * (3 - np.sqrt(5)) * np.arange(n), 2 * np.pi) - np.pi
    radii = 2 + 0.1 * np.cos(3 * theta) * np.sin(2 * phi)
    return np.column_stack([radii * np.sin(theta) * np.cos(phi), radii * np.sin(theta) * np.sin(phi),
                            radii * np.cos(theta)])


def bumpy_icosphere(s, scale=1.0):
    v, f = shrs.icosphere(s)
    return v * (1 + 0.2 * v[:, :1] ** 2) * scale, f


if kind == "fit":
    n, lmax, nu, route = spec["n"], spec["lmax"], spec["nu"], spec["solver"]
    points = fibonacci_points(n)
    if isinstance(nu, str):
        estimate = _core.fit_bytes(n, lmax, 1, 0.0, "laplace-beltrami", route, nu)
    else:
        estimate = _core.fit_bytes(n, lmax, 1, nu, "laplace-beltrami", route)
    shrs.fit(points[:60], 2, 1e-3)
    work = lambda: shrs.fit(points, lmax, nu, solver=route).solver
elif kind == "spherical-map-fit":
    import trimesh
    from shrs._spherical_map import map_bytes

    vertices, faces = bumpy_icosphere(spec["subdivisions"])
    n, lmax, nu = len(vertices), spec["lmax"], spec["nu"]
    estimate = max(map_bytes(n), _core.fit_bytes(n, lmax, 3, nu, "laplace-beltrami", "auto"))
    small = bumpy_icosphere(2)
    shrs.fit(trimesh.Trimesh(*small, process=False), 4, nu, method="spherical-map")
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    work = lambda: shrs.fit(mesh, lmax, nu, method="spherical-map").method
else:
    import trimesh
    from shrs._quality import report_bytes

    ov, of = bumpy_icosphere(spec["original"])
    rv, rf = bumpy_icosphere(spec["remesh"], 1.01)
    original, remesh = trimesh.Trimesh(ov, of, process=False), trimesh.Trimesh(rv, rf, process=False)
    estimate = report_bytes(len(of), len(rf))
    tiny = trimesh.Trimesh(*shrs.icosphere(1), process=False)
    shrs.quality(tiny, tiny)
    work = lambda: "quality" if shrs.quality(original, remesh).watertight else "not watertight"
import gc, os
gc.collect()


def status(field):
    with open("/proc/self/status") as lines:
        return next(int(line.split()[1]) * 1024 for line in lines if line.startswith(field + ":"))


# ru_maxrss is carried across fork and exec, so a child of a large pytest process starts with
# its parent's peak. The address space's own high-water mark (VmHWM) is not; writing 5 to
# clear_refs also resets it to the resident size now, so the peak below is the work's.
try:
    with open("/proc/self/clear_refs", "w") as clear:
        clear.write("5")
except OSError:
    pass
before = status("VmRSS")
try:
    outcome = work()
except shrs.MemoryLimitError as exc:
    outcome = "MemoryLimitError: " + str(exc)
peak = status("VmHWM") - before
print(json.dumps({"estimate": estimate, "peak": peak, "outcome": outcome}))
"""


def measure(spec: dict, limit: str = "") -> dict:
    env = dict(os.environ)
    env.pop("SHRS_MAX_MEMORY", None)
    # One malloc arena: freed blocks in the pool threads' own arenas are kept and not reused
    # by the other threads, which moved the peak by up to 40% from run to run. That waste is
    # the allocator's, not an allocation the estimate could count.
    env["MALLOC_ARENA_MAX"] = "1"
    if limit:
        env["SHRS_MAX_MEMORY"] = limit
    out = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(spec)], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def fit(solver: str, n: int, lmax: int, nu) -> dict:
    return {"kind": "fit", "solver": solver, "n": n, "lmax": lmax, "nu": nu}


CASES = {
    # The Gram matrix beside a block of basis rows, then beside its factor.
    "dense Gram": (fit("normal-equations", 4000, 40, 1e-4), "normal-equations"),
    "dense Gram, many points": (fit("normal-equations", 20000, 30, 1e-4), "normal-equations"),
    # The Gram matrix, its copy and factor, the ring tables.
    "moments": (fit("gram-moments", 20000, 40, 1e-4), "gram-moments"),
    # The moments' transform at twice the degree, then the operator's tables.
    "pcg": (fit("pcg", 50000, 160, 1e-4), "pcg"),
    "pcg, many points": (fit("pcg", 200000, 100, 1e-4), "pcg"),
    # The n × n kernel, factored in place; at high degree the adjoint's accumulators.
    "kernel form": (fit("kernel-form", 3000, 60, 1e-3), "kernel-form"),
    "kernel form, high degree": (fit("kernel-form", 1000, 1000, 1e-3), "kernel-form"),
    # A^T W A, the standard form, its eigenvectors and workspace, the leave-one-out rows.
    "nu loo": (fit("auto", 4000, 40, "loo"), "gram-moments"),
    "nu loo, fewer points than coefficients": (fit("auto", 1500, 40, "loo"), "kernel-form"),
    "nu gcv": (fit("auto", 4000, 40, "gcv"), "gram-moments"),
    "spherical map": ({"kind": "spherical-map-fit", "subdivisions": 5, "lmax": 40, "nu": 1e-4}, "spherical-map"),
    "quality report": ({"kind": "quality", "original": 7, "remesh": 6}, "quality"),
    "quality report, finer remesh": ({"kind": "quality", "original": 6, "remesh": 7}, "quality"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_memory_estimate_is_within_a_quarter_of_the_measured_peak(name):
    spec, outcome = CASES[name]
    # A shared machine's page reclaim and scheduling still move a peak by a few percent: up
    # to three runs, and one within a quarter passes. An estimate that is wrong is wrong in
    # every run.
    for _ in range(3):
        got = measure(spec)
        assert got["outcome"] == outcome, got
        assert got["estimate"] > 50 * 2**20, got  # the work dominates the interpreter's own wobble
        if abs(got["estimate"] - got["peak"]) <= 0.25 * got["peak"]:
            break
    assert abs(got["estimate"] - got["peak"]) <= 0.25 * got["peak"], got


@pytest.mark.parametrize("name", ["kernel form", "nu loo", "nu loo, fewer points than coefficients", "spherical map",
                                  "quality report"])
def test_a_budget_below_the_estimate_refuses_before_allocating(name):
    spec, _ = CASES[name]
    estimate = measure(spec, limit="1T")["estimate"]
    got = measure(spec, limit=str(estimate // 2))
    assert got["outcome"].startswith("MemoryLimitError") and "SHRS_MAX_MEMORY" in got["outcome"], got
    assert got["peak"] < 0.1 * estimate, got  # refused before the big buffers were allocated


def test_remesh_report_is_weighed_before_the_fit(tmp_path):
    """``shrs remesh --report`` refuses a report the budget cannot hold before it fits or
    writes anything (the fit alone fits the budget)."""
    import numpy as np
    import trimesh

    import shrs
    from shrs import _core
    from shrs._quality import report_bytes

    v, f = shrs.icosphere(6)
    source = tmp_path / "in.ply"
    trimesh.Trimesh(v * (1 + 0.2 * v[:, :1] ** 2), f, process=False).export(source)
    report = report_bytes(len(f), 20 * 4**7)
    fit_needs = _core.fit_bytes(len(v), 8, 1, 0.0, "none", "auto")
    assert fit_needs < report // 4
    env = dict(os.environ, SHRS_MAX_MEMORY=str(report // 2))
    out_file = tmp_path / "out.ply"
    run = subprocess.run([sys.executable, "-m", "shrs", "remesh", str(source), str(out_file), "--lmax", "8",
                          "--sphere", "icosphere:7", "--report"], env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 6, (run.returncode, run.stderr)
    assert "quality report" in run.stderr and "SHRS_MAX_MEMORY" in run.stderr
    assert not out_file.exists()
