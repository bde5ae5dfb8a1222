"""The ``shrs batch`` command: its arguments and its terminal output."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ._cli_options import add_fit_options
from .errors import BatchError, ParameterError


def add_batch_parser(sub: Any, common: argparse.ArgumentParser) -> None:
    """Add ``shrs batch`` to the CLI's subparsers.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The CLI's subparsers.
    common : argparse.ArgumentParser
        The options every command shares (``--debug``).
    """
    p = sub.add_parser(
        "batch", parents=[common],
        help="fit many meshes (files, folders, globs) into an output folder; resumable, local or on Dask",
        description="Fit every input mesh and write fits/NAME.npz, meshes/NAME.ply (with --remesh/--inpaint), "
                    "a results table and an aicsshparam-compatible coefficients table to --out. Inputs that fail "
                    "are recorded and the run goes on; the exit code is 8 if any failed. A re-run skips inputs "
                    "whose outputs are complete and up to date (by a hash of the input and the parameters).",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="mesh files, folders (searched recursively) or glob patterns")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    # The same flags as shrs fit (--lmax, --nu with loo/gcv/lcurve, --method, --star-check, ...);
    # --star-check defaults to ignore: the table records every mesh's figure instead.
    add_fit_options(p, star_check_default="ignore",
                    star_check_help=" (ignore: the results table records each mesh's radial_fold_area_fraction; "
                                    "warn: the message goes to its warnings column; error: the mesh fails)")
    p.add_argument("--remesh", metavar="SPHERE", help="also write a remesh: icosphere:S or uv:NLATxNLON")
    p.add_argument("--inpaint", action="store_true",
                   help="also write the input with its holes filled, as shrs inpaint does (settings chosen per mesh)")
    p.add_argument("--mesh-format", default="ply", help="extension of the remeshed outputs (default ply)")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one process, Rust threads on every core; 0: one per core)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="run on a Dask cluster: a scheduler address (tcp://host:8786) or local[:N] for a LocalCluster "
                        "of N workers; needs pip install shrs[dask]")
    p.add_argument("--table", choices=["parquet", "csv"], default=None,
                   help="table format (default parquet when pyarrow is installed, else csv)")
    p.add_argument("--force", action="store_true", help="redo inputs whose outputs are already up to date")
    p.add_argument("--quiet", action="store_true", help="print only the summary")


def _dask_client(address: str):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ParameterError("--dask needs dask.distributed: pip install 'shrs[dask]'") from None
    if address == "local" or address.startswith("local:"):
        _, _, count = address.partition(":")
        try:
            n = int(count) if count else None
        except ValueError:
            raise ParameterError(f"--dask {address!r}: use local or local:N") from None
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    try:
        return Client(address), None
    except Exception as exc:  # distributed raises ValueError, OSError, TimeoutError, ... for a bad address
        raise ParameterError(f"--dask {address!r}: cannot connect to a Dask scheduler there ({type(exc).__name__}: "
                             f"{exc}); give its address (tcp://host:8786) or local[:N]") from None


def run(args: argparse.Namespace) -> int:
    """Run ``shrs batch``.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments of ``shrs batch``.

    Returns
    -------
    int
        0 when every input was fitted (or up to date).

    Raises
    ------
    BatchError
        When some inputs failed (exit code 8); the others are done and recorded.
    """
    from .batch import run_batch, utf8_text

    if args.dask and args.workers is not None:
        raise ParameterError("use either --workers or --dask, not both")
    tty = sys.stderr.isatty()

    def line(row, done, total):
        if args.quiet:
            return
        what = "resumed" if row.get("resumed") else row["status"]
        detail = f": {row['error']}" if row["status"] != "ok" else f" msd {row['msd']:.6g} ({row['seconds']:.3f} s)"
        if row["status"] == "ok" and row["nu_rule"] != "fixed":
            detail += f" nu {row['nu']:.3g} by {row['nu_rule']}"
        if row["status"] == "ok" and args.method != "radial":
            detail += f" method {row['method']}"
        # A file name that is not valid UTF-8 is shown with \xNN escapes, never a UnicodeEncodeError.
        print(utf8_text(f"[{done}/{total}] {row['path']} {what}{detail}"), flush=True)

    progress: Any = (not args.quiet) if tty else line
    client = cluster = None
    if args.dask:
        client, cluster = _dask_client(args.dask)
    try:
        summary = run_batch(
            args.inputs, args.out, args.lmax, args.nu,
            remesh=args.remesh, inpaint=args.inpaint, executor=client, workers=args.workers, progress=progress,
            force=args.force, table=args.table, mesh_format=args.mesh_format, regulariser=args.regulariser,
            centre=args.centre, weights=None if args.weights == "none" else args.weights, method=args.method,
            star_check=args.star_check, solver=args.solver,
        )
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    kept = f"; {summary.earlier} rows of earlier runs kept" if summary.earlier else ""
    print(utf8_text(f"{summary.total} inputs: {summary.fitted} fitted, {summary.resumed} up to date, "
                    f"{summary.failed} failed in {summary.seconds:.1f} s ({summary.rate:.2f} meshes/s); tables "
                    f"{summary.results_table}, {summary.coefficients_table}{kept}"))
    if summary.failed:
        if tty and not args.quiet:
            for path, error in summary.failures[:20]:
                print(f"  failed: {path}: {error}", file=sys.stderr)
        raise BatchError(f"{summary.failed} of {summary.total} inputs failed; see {summary.results_table}")
    return 0
