"""Interruption latency of each long phase of a fit (issue 17 item 4; docs/reliability.md).

For each case a `shrs fit` runs in a child process; SIGINT lands after each of a few
delays chosen to fall inside the named phase, and the time from the signal to the
child's exit is printed. The figure includes Python's own exit (freeing the arrays,
removing the temporary file). Run from the repository root:

    python benches/interrupt_latency.py [CASE ...]
"""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"

# name: (uv-sphere size or shared mesh, fit arguments, delays in seconds)
CASES = {
    "row assembly (60,025 points, lmax 80)": (245, ["--lmax", "80", "--nu", "1e-6", "--solver", "normal-equations"], [2, 6]),
    # the 31 s case: n >= k, so the primal k x k eigendecomposition (k = 5,041)
    "nu=loo eigendecomposition (8,100 points, lmax 70)": (90, ["--lmax", "70", "--nu", "loo"], [6, 15, 25]),
    "nu=gcv kernel eigendecomposition (4,096 points, lmax 100)": (64, ["--lmax", "100", "--nu", "gcv"], [4, 10]),
    # the 16 s case: the fill of the 8,100^2 kernel matrix, then its factorisation
    "kernel-form fill and factorisation (8,100 points, lmax 1000)": (
        90, ["--lmax", "1000", "--nu", "1e-4", "--solver", "kernel-form"], [3, 8, 14]),
    "gram-moments Gram assembly (4,096 points, lmax 100)": (
        64, ["--lmax", "100", "--nu", "1e-4", "--solver", "gram-moments"], [2.5, 6]),
    "pcg iterations (16,384 points, lmax 250)": (128, ["--lmax", "250", "--nu", "1e-6", "--solver", "pcg"], [4, 8]),
    "spherical map relaxation (armadillo)": ("igltut__armadillo.obj", ["--lmax", "10", "--method", "spherical-map"], [4]),
}


def measure(size, arguments, delay: float, folder: Path) -> str:
    if isinstance(size, str):
        mesh, make = str(MESHES / size), ""
    else:
        mesh = str(folder / f"uv{size}.ply")
        make = (f"import trimesh, pathlib\n"
                f"if not pathlib.Path({mesh!r}).exists():\n"
                f"    v, f = shrs.uv_sphere({size}, {size})\n"
                f"    shrs.save_mesh(trimesh.Trimesh(v * [1.2, 1.0, 0.9], f, process=False), {mesh!r})\n")
    out = folder / "fit.npz"
    # A shell's background job starts with SIGINT ignored, and Python then installs no
    # handler: restore Python's own, as an interactive start would have it.
    script = f"import signal, sys, shrs, shrs.cli\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n{make}print('READY', flush=True)\n" + textwrap.dedent(
        f"sys.exit(shrs.cli.main(['fit', {mesh!r}, *{arguments!r}, '-o', {str(out)!r}, '--force']))\n")
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "READY"
    time.sleep(delay)
    if child.poll() is not None:
        return f"finished before {delay} s"
    sent = time.monotonic()
    child.send_signal(signal.SIGINT)
    child.wait()
    return f"{time.monotonic() - sent:.2f} s (exit {child.returncode})"


def main(selected: list[str]) -> None:
    with tempfile.TemporaryDirectory() as folder:
        for name, (size, arguments, delays) in CASES.items():
            if selected and not any(s in name for s in selected):
                continue
            for delay in delays:
                print(f"{name}, SIGINT at {delay} s: {measure(size, arguments, delay, Path(folder))}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
