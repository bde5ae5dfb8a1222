"""Issue 18's two CLI overheads, as ratios measured in one run.

    python benches/batch_overhead.py [--meshes 60] [--vertices 10000] [--lmax 20] [--repeats 3]
                                     [--inpaint-vertices 130000] [--profile FILE]

(a) ``shrs batch`` over N bumpy closed meshes of about 10k vertices (PLY files), lmax 20,
``--remesh icosphere:4``, each in a fresh process: (its wall time − a fresh ``shrs --help``)
against the sum of the bare fits ``shrs.fit(points, 20, nu)`` of the same vertices, in-process.
Target: at most 1.5×.

(b) ``shrs inpaint IN OUT`` in a fresh process on a 130k-vertex bumpy sphere with a polar
hole, against the same load + inpaint + write in-process. Target: at most 0.5 s more.

Every figure is the best of ``--repeats`` rounds, the figures of a ratio taken in turns within
each round (fresh output folders each time). With
``--profile FILE`` the batch is also run once under cProfile (not timed) and its profile
written there. Prints a Markdown table; docs/benchmarks.md records one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

import shrs
from shrs._io import save_mesh


def bumpy_meshes(folder: Path, count: int, n_vertices: int, seed: int = 0):
    """``count`` star-shaped bumpy closed meshes of about ``n_vertices`` vertices, as PLY."""
    n_lat = max(8, int(round(np.sqrt(n_vertices / 2))))
    unit, faces = shrs.uv_sphere(n_lat, 2 * n_lat)
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(count):
        x, y, z = unit.T
        a = rng.normal(scale=0.08, size=6)
        radius = 1 + a[0] * x * y + a[1] * (3 * z**2 - 1) + a[2] * x**3 + a[3] * np.sin(4 * y) * z \
            + 0.02 * a[4] * np.cos(9 * x)
        path = folder / f"mesh_{i:04d}.ply"
        trimesh.Trimesh(unit * radius[:, None] * [1.3, 1.0, 0.85], faces, process=False).export(path)
        paths.append(path)
    return paths


def holed_sphere(path: Path, n_vertices: int) -> None:
    """The 130k-vertex bumpy sphere with a 15° polar hole of benches/pipeline_speed.py."""
    sys.path.insert(0, str(Path(__file__).parent))
    from pipeline_speed import holed_bumpy_sphere

    holed_bumpy_sphere(n_vertices).export(path)


def shrs_command() -> list:
    """The ``shrs`` console script of this interpreter's environment (else ``python -m shrs.cli``)."""
    script = Path(sys.executable).with_name("shrs")
    return [str(script)] if script.exists() else [sys.executable, "-m", "shrs.cli"]


def wall(command: list) -> float:
    start = time.perf_counter()
    done = subprocess.run(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}): {done.stderr}")
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=int, default=60)
    parser.add_argument("--vertices", type=int, default=10_000)
    parser.add_argument("--lmax", type=int, default=20)
    parser.add_argument("--nu", type=float, default=1e-4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--inpaint-vertices", type=int, default=130_000)
    parser.add_argument("--table", choices=["parquet", "csv"], default=None,
                        help="the batch's --table (default: the CLI's default, parquet with pyarrow)")
    parser.add_argument("--profile", help="also run the batch once in-process under cProfile, written here")
    parser.add_argument("--skip-inpaint", action="store_true")
    parser.add_argument("--skip-stages", action="store_true",
                        help="no stage timers (they name this version's modules; for timing an older checkout "
                             "through PYTHONPATH)")
    args = parser.parse_args()
    shrs_cli = shrs_command()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        folder = tmp / "in"
        folder.mkdir()
        paths = bumpy_meshes(folder, args.meshes, args.vertices)
        points = [np.asarray(shrs.load(p).vertices) for p in paths]

        # The reference: the bare fits of the same vertices, in this process. The three
        # figures are taken in turns, round after round, so a change in the machine's load
        # (it is shared) reaches all three; each is the best of its rounds.
        shrs.fit(points[0], args.lmax, args.nu)  # warm the thread pool and the caches
        batch_command = [*shrs_cli, "batch", str(folder), "--lmax", str(args.lmax), "--nu", repr(args.nu),
                         "--remesh", "icosphere:4", "--quiet"] + (["--table", args.table] if args.table else [])
        bares, helps, batches = [], [], []
        for i in range(args.repeats):
            bares.append(sum(_timed(lambda: shrs.fit(p, args.lmax, args.nu)) for p in points))
            helps.append(wall(shrs_cli + ["--help"]))
            out = tmp / f"out{i}"
            batches.append(wall(batch_command + ["--out", str(out)]))
            shutil.rmtree(out)
        bare, helps, batch = min(bares), min(helps), min(batches)
        ratio = (batch - helps) / bare
        rows.append(("sum of the bare fits `shrs.fit(points, lmax, nu)`, in-process", bare, ""))
        rows.append(("fresh `shrs --help`", helps, ""))
        rows.append((f"fresh `shrs batch` of {args.meshes} meshes, `--remesh icosphere:4`", batch,
                     f"{args.meshes / (batch - helps):.1f} meshes/s"))
        rows.append(("(batch − help) / bare fits (target ≤ 1.5×)", None, f"**{ratio:.2f}×**"))
        if args.profile:
            profile_batch(folder, tmp / "profiled", args, Path(args.profile))
        stages = {} if args.skip_stages else stage_times(batch_command[len(shrs_cli):] + ["--out", str(tmp / "timed")])

        if not args.skip_inpaint:
            holed = tmp / "holed.ply"
            holed_sphere(holed, args.inpaint_vertices)
            inpaint_out = tmp / "inpainted.ply"

            def in_process():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    mesh = shrs.load(holed)
                    save_mesh(shrs.inpaint(mesh), inpaint_out, force=True)

            in_process()  # warm: the first call pays for lazy imports the CLI pays for too
            insides, freshes = [], []
            for _ in range(args.repeats):
                insides.append(_timed(in_process))
                freshes.append(wall(shrs_cli + ["inpaint", str(holed), str(inpaint_out), "--force"]))
            inside, fresh = min(insides), min(freshes)
            rows.append((f"`shrs.inpaint` of a {args.inpaint_vertices // 1000}k-vertex mesh with a hole, load and "
                         "write included, in-process", inside, ""))
            rows.append(("fresh `shrs inpaint IN OUT`", fresh, ""))
            rows.append(("fresh CLI − in-process (target ≤ 0.5 s)", None, f"**{fresh - inside:+.2f} s**"))

    print()
    print(f"{args.meshes} meshes of {len(points[0])} vertices, lmax {args.lmax}, nu {args.nu:g}, best of "
          f"{args.repeats}; {os.cpu_count()} cores, {shrs.get_num_threads()} Rust threads, Python "
          f"{platform.python_version()}, shrs {shrs.__version__}, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())} at the end")
    print()
    print("| what | wall time | figure |")
    print("|---|---|---|")
    for label, seconds, figure in rows:
        print(f"| {label} | {'' if seconds is None else f'{seconds:.3f} s'} | {figure} |")
    if not stages:
        return
    print()
    whole = stages["the batch command, whole"]
    print("Where one fresh batch's time goes: timers around its stages, in one more run (so under its own load; "
          "the shares are the figures to compare). Stages nest: the solve is part of shrs.fit, the ray coverage "
          "part of the remesh.")
    print()
    print("| stage | seconds | per mesh | share of the batch command |")
    print("|---|---|---|---|")
    for label, seconds in sorted(stages.items(), key=lambda item: -item[1]):
        print(f"| {label} | {seconds:.3f} | {1e3 * seconds / args.meshes:.1f} ms | {100 * seconds / whole:.0f}% |")


def _timed(work) -> float:
    start = time.perf_counter()
    work()
    return time.perf_counter() - start


#: Run in a fresh process: the batch with timers around its stages, printed as JSON.
_STAGE_TIMER = r"""
import json, sys, time
t0 = time.perf_counter()
import shrs, shrs.cli
from shrs import _core, _fit, _io, _batch_files, _batch_stream, _batch_tables, coverage
imported = time.perf_counter() - t0
spent = {}
def timed(owner, name, label):
    inner = getattr(owner, name)
    def wrapper(*a, **k):
        start = time.perf_counter()
        try:
            return inner(*a, **k)
        finally:
            spent[label] = spent.get(label, 0.0) + time.perf_counter() - start
    setattr(owner, name, wrapper)
timed(_batch_stream, "load_plain", "read the mesh (Rust reader)")
timed(_core, "fit_directions", "the fit's solve (_core.fit_directions)")
timed(_batch_stream, "fit", "shrs.fit, whole")
timed(_fit.SHFit, "_plain_remesh", "remesh, whole")
timed(coverage._core, "ray_coverage", "remesh: ray coverage (_core.ray_coverage)")
timed(_fit.SHFit, "_save", "write the fit file")
timed(_batch_files, "write_mesh_file", "write the remesh (PLY)")
timed(_batch_files, "_file_digest", "hash the input (SHA-256)")
timed(_batch_files, "_crc32", "CRC-32 of the outputs")
timed(_io.SyncBarrier, "sync", "durability barriers (syncfs)")
timed(_batch_tables._TableWriter, "close", "write the two tables")
start = time.perf_counter()
shrs.cli.main(sys.argv[1:])
spent["the batch command, whole"] = time.perf_counter() - start
spent["import shrs and its CLI"] = imported
print(json.dumps(spent))
"""


def stage_times(command_args: list) -> dict:
    """Seconds per stage of one fresh batch process (timers around the functions, no profiler)."""
    done = subprocess.run([sys.executable, "-c", _STAGE_TIMER, *command_args], capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"the timed batch failed: {done.stderr}")
    import json

    return json.loads(done.stdout.strip().splitlines()[-1])


def profile_batch(folder: Path, out: Path, args, target: Path) -> None:
    """The batch's CLI entry point run under cProfile in this process (imports already paid)."""
    import cProfile

    from shrs.cli import main as cli_main

    argv = ["batch", str(folder), "--out", str(out), "--lmax", str(args.lmax), "--nu", repr(args.nu),
            "--remesh", "icosphere:4", "--quiet"] + (["--table", args.table] if args.table else [])
    profiler = cProfile.Profile()
    profiler.runcall(cli_main, argv)
    profiler.dump_stats(str(target))
    print(f"profile written to {target}", flush=True)


if __name__ == "__main__":
    main()
