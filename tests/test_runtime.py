"""Issue 17, items 2, 3 and 15: the thread pool and the environment.

A pool that cannot start all its threads falls back to fewer with a warning; a child made
by fork() rebuilds the pool instead of waiting forever on its parent's threads; an
unreadable SHRS_MAX_MEMORY or SHRS_NUM_THREADS is refused, not ignored. The interruption
latency of the long phases (item 4) is tested with the other signal tests in
test_reliability.py. Each case is a row of docs/reliability.md.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import trimesh

import shrs
from shrs import _core
from shrs.errors import ParameterError

from conftest import assert_one_line_error


def run_python(script: str, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    full_env = {k: v for k, v in os.environ.items() if k not in ("SHRS_NUM_THREADS", "SHRS_MAX_MEMORY")}
    full_env.update(env or {})
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script)], capture_output=True, text=True,
                          env=full_env, timeout=timeout)


def points(n: int = 400) -> np.ndarray:
    """The same ellipsoid as the subprocess scripts build."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    a = np.pi * (1 + 5 ** 0.5) * i
    return np.c_[1.2 * r * np.cos(a), r * np.sin(a), 0.9 * z]


# ---------------------------------------------------------------------------------------
# item 15: the environment variables are parsed strictly

BAD_MEMORY = ["1e9", "lots", "-5G", "", "  ", "5X", "1.2.3", "0x10", "inf", "1,5G"]
BAD_THREADS = ["abc", "-3", "", "2.5", "1e2", "4097", "100000"]


@pytest.mark.parametrize("variable,value", [("SHRS_MAX_MEMORY", v) for v in BAD_MEMORY]
                         + [("SHRS_NUM_THREADS", v) for v in BAD_THREADS])
def test_an_unreadable_environment_variable_is_a_parameter_error(monkeypatch, variable, value):
    monkeypatch.setenv(variable, value)
    shown = '"' + value + '"'
    with pytest.raises(ParameterError, match=re.escape(f"invalid {variable}: {shown}")):
        shrs.fit(points(), 4, nu=1e-4)
    with pytest.raises(ParameterError, match=variable):
        shrs.get_num_threads()


@pytest.mark.parametrize("variable,value", [("SHRS_MAX_MEMORY", "lots"), ("SHRS_NUM_THREADS", "-3")])
def test_the_cli_refuses_an_unreadable_environment_variable_with_exit_4(tmp_path, variable, value):
    mesh = tmp_path / "ball.ply"
    vertices, faces = shrs.icosphere(2)
    shrs.save_mesh(trimesh.Trimesh(vertices, faces), mesh)
    done = subprocess.run([sys.executable, "-m", "shrs", "fit", str(mesh), "--lmax", "4", "-o", str(tmp_path / "f.npz")],
                          capture_output=True, text=True, env=dict(os.environ, **{variable: value}), timeout=120)
    assert f"invalid {variable}" in assert_one_line_error(done, 4)
    assert not (tmp_path / "f.npz").exists()


@pytest.mark.parametrize("value,expected", [
    ("1000000000", 10**9), ("512M", 512 * 2**20), ("1G", 2**30), (" 2g ", 2 * 2**30), ("1.5GiB", 3 * 2**29),
    ("64 KB", 64 * 1024), ("3T", 3 * 2**40), ("100B", 100),
])
def test_the_documented_memory_sizes_are_read(monkeypatch, value, expected):
    monkeypatch.setenv("SHRS_MAX_MEMORY", value)
    assert _core.memory_budget() == (expected, "limit set by SHRS_MAX_MEMORY")


def test_a_memory_limit_that_parses_is_enforced(monkeypatch):
    monkeypatch.setenv("SHRS_MAX_MEMORY", "1K")
    with pytest.raises(shrs.MemoryLimitError, match="SHRS_MAX_MEMORY"):
        shrs.fit(points(), 10, nu=1e-4)


@pytest.mark.parametrize("value,expected", [("1", 1), (" 3 ", 3), ("0", os.cpu_count())])
def test_the_thread_count_is_read_at_start_up(value, expected):
    done = run_python("import shrs; print(shrs.get_num_threads())", env={"SHRS_NUM_THREADS": value})
    assert done.returncode == 0, done.stderr
    assert int(done.stdout) == expected


# ---------------------------------------------------------------------------------------
# item 3: fork

FORK_SCRIPT = """
    import multiprocessing, numpy as np, shrs
    i = np.arange(600) + 0.5
    z = 1 - 2 * i / 600; r = np.sqrt(1 - z * z); a = np.pi * (1 + 5 ** 0.5) * i
    points = np.c_[1.2 * r * np.cos(a), r * np.sin(a), 0.9 * z]

    def job(lmax):
        return shrs.fit(points, lmax, nu=1e-4).coefficients

    if __name__ == "__main__":
        parent = {lmax: job(lmax) for lmax in (4, 8)}  # the pool is running before the fork
        with multiprocessing.get_context("fork").Pool(2) as pool:
            children = pool.map_async(job, [4, 8, 8, 4]).get(timeout=60)
        for lmax, got in zip([4, 8, 8, 4], children):
            np.testing.assert_allclose(got, parent[lmax], rtol=0, atol=1e-13)
        print("children", len(children), "threads", shrs.get_num_threads())
"""


@pytest.mark.parametrize("threads", [None, "1"], ids=["default", "one-thread"])
def test_a_forked_child_rebuilds_the_pool_and_gets_the_parents_results(threads):
    env = {} if threads is None else {"SHRS_NUM_THREADS": threads}
    try:
        done = run_python(FORK_SCRIPT, env=env, timeout=150)
    except subprocess.TimeoutExpired:
        raise AssertionError("a forked child hung in its first shrs call")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("children 4"), done.stdout


# ---------------------------------------------------------------------------------------
# item 2: a pool that cannot start all its threads

FALLBACK_SCRIPT = """
    import resource, sys, warnings
    import numpy as np, shrs, shrs._fit, trimesh  # imported before the limit: it needs the room
    i = np.arange(400) + 0.5
    z = 1 - 2 * i / 400; r = np.sqrt(1 - z * z); a = np.pi * (1 + 5 ** 0.5) * i
    points = np.c_[1.2 * r * np.cos(a), r * np.sin(a), 0.9 * z]
    size = next(int(line.split()[1]) * 1024 for line in open("/proc/self/status") if line.startswith("VmSize:"))
    # Address space for a few dozen thread stacks, not 400: the same refusal as ulimit -u
    # gives, which root (who ignores RLIMIT_NPROC) can also provoke.
    resource.setrlimit(resource.RLIMIT_AS, (size + 300 * 2**20, resource.RLIM_INFINITY))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        coefficients = shrs.fit(points, 6, nu=1e-4).coefficients
        again = shrs.fit(points, 6, nu=1e-4).coefficients
    np.save(sys.argv[1] if len(sys.argv) > 1 else "/dev/null", coefficients)
    print(shrs.get_num_threads())
    for w in caught:
        print(w.category.__name__, w.message)
"""


def test_a_pool_that_cannot_start_every_thread_falls_back_with_a_warning(tmp_path):
    out = tmp_path / "c.npy"
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(FALLBACK_SCRIPT), str(out)], capture_output=True,
                          text=True, env=dict(os.environ, SHRS_NUM_THREADS="400"), timeout=120)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "PanicException" not in done.stderr
    lines = done.stdout.strip().splitlines()
    threads = int(lines[0])
    assert 1 <= threads < 400
    # one warning, at the first call only, naming the variable and the count in use
    assert len(lines) == 2, lines
    assert lines[1].startswith("RuntimeWarning shrs could not start 400 worker threads")
    assert f"so it runs {threads}; set SHRS_NUM_THREADS={threads}" in lines[1]
    np.testing.assert_allclose(np.load(out), shrs.fit(points(), 6, nu=1e-4).coefficients, rtol=0, atol=1e-13)
