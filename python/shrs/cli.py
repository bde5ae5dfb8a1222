"""The ``shrs`` command.

Every failure prints one line, ``shrs: error: …``, and exits with the code of its error
class (see :data:`shrs.errors.EXIT_CODES`; 2 is a usage error, 130 an interrupt, 143 a
SIGTERM, as a batch scheduler sends at a time limit). ``--debug`` shows the traceback instead.
Both signals stop the work the same way, so partial outputs' temporary files are removed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import List, Optional

from ._cli_options import _centre, _float, _nonnegative_int, _nu, add_fit_options  # noqa: F401
from .batch_cli import add_batch_parser, run as run_batch_command
from .errors import EXIT_CODES, ParameterError, ShrsError, StarShapeWarning


def _sphere_spec(text: str) -> dict:
    """``--sphere``: :func:`shrs._args.parse_sphere_spec`, as a usage error."""
    from ._args import parse_sphere_spec

    try:
        return parse_sphere_spec(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line, like every other shrs error (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"shrs: error: {message} (usage: {self.prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    fit_opts = argparse.ArgumentParser(add_help=False)
    add_fit_options(fit_opts)
    fit_opts.add_argument("--merge-vertices", action="store_true", help="merge duplicate vertices when loading")
    out_opts = argparse.ArgumentParser(add_help=False)
    out_opts.add_argument("--force", action="store_true", help="replace an existing output file")

    parser = _Parser(
        prog="shrs",
        description="Spherical-harmonic surfaces from triangle meshes: fit, measure, remesh, fill holes.",
        epilog="Exit codes: 0 ok, 2 usage, 3 mesh or file, 4 parameter, 5 solve, 6 memory, "
               "7 output exists, 8 batch finished with failures, 70 internal, 130 interrupted, 143 terminated.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("fit", parents=[common, fit_opts, out_opts], help="fit a mesh and print msd, xsd and timing")
    p.add_argument("mesh", help="input mesh (OBJ, PLY, OFF, STL)")
    p.add_argument("-o", "--output", help="write the fit to this .npz file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--plot", help="write the mesh shaded by per-vertex residual (PNG) here")

    p = sub.add_parser("remesh", parents=[common, fit_opts, out_opts], help="fit a mesh and evaluate it on a regular sphere mesh")
    p.add_argument("mesh", help="input mesh")
    p.add_argument("out", help="output mesh (extension picks the format)")
    p.add_argument("--sphere", type=_sphere_spec, default={"sphere": "icosphere", "subdivisions": 4},
                   help="icosphere:S (default icosphere:4) or uv:NLATxNLON")
    p.add_argument("--report", action="store_true",
                   help="print the quality report: distances both ways, crumpled faces, triangle quality, topology")
    p.add_argument("--plot", help="write the input and the remesh side by side (PNG) here")

    inpaint_opts = argparse.ArgumentParser(add_help=False)
    add_fit_options(inpaint_opts, lmax_required=False)
    inpaint_opts.add_argument("--merge-vertices", action="store_true", help="merge duplicate vertices when loading")
    p = sub.add_parser("inpaint", parents=[common, inpaint_opts, out_opts],
                       help="fill a mesh's holes with SH-shaped patches, keeping the input (--remesh: remesh the whole fit)")
    p.add_argument("mesh", help="input mesh")
    p.add_argument("out", help="output mesh, watertight")
    p.add_argument("--nu-scaled", type=_float, default=None,
                   help="scale-free nu instead of --nu (the same smoothing on any vertex count; see docs/inpainting.md)")
    p.add_argument("--remesh", action="store_true",
                   help="the paper's mode: remesh the whole fit onto an icosphere instead of keeping the input")
    p.add_argument("--subdivisions", type=_nonnegative_int, default=None,
                   help="with --remesh: icosphere level (default: enough vertices to match the input, at most 7)")

    p = sub.add_parser("sweep", parents=[common], help="msd and xsd over a grid of lmax x nu (the paper's Tables 1-2)")
    p.add_argument("mesh", help="input mesh")
    p.add_argument("--lmax", default="10,20,40,60", help="comma-separated degrees (default 10,20,40,60)")
    p.add_argument("--nu", default="0,5e-5,1e-4,2e-4,5e-4,1e-3", help="comma-separated nu values")
    p.add_argument("--regulariser", default="laplace-beltrami", help="laplace-beltrami (default), identity or none")
    p.add_argument("--centre", type=_centre, default="centroid", help="centroid (default), area, or X,Y,Z")
    p.add_argument("--weights", choices=["none", "area"], default="none")
    p.add_argument("--csv", help="write the grid as CSV here")
    p.add_argument("--plot", help="write msd/xsd heat maps (PNG) here")
    p.add_argument("--force", action="store_true", help="replace existing outputs")

    add_batch_parser(sub, common)
    p = sub.add_parser("plot", parents=[common, fit_opts],
                       help="fit a mesh and write the paper's pictures: residual shading, or remeshes at several lmax")
    p.add_argument("mesh", help="input mesh")
    p.add_argument("out", help="output PNG")
    p.add_argument("--kind", choices=["residuals", "remesh"], default="residuals",
                   help="residuals (Figure 5, default) or remesh (Figures 6/7: one panel per --lmax-list degree)")
    p.add_argument("--lmax-list", default=None, help="comma-separated degrees for --kind remesh (default: --lmax)")
    p.add_argument("--subdivisions", type=_nonnegative_int, default=4, help="icosphere level for --kind remesh")
    p.add_argument("--force", action="store_true", help="replace an existing output file")

    p = sub.add_parser("demo", parents=[common], help="run the main job on a mesh shrs generates itself")
    p.add_argument("outdir", nargs="?", default="shrs-demo", help="output folder (default ./shrs-demo)")
    p.add_argument("--force", action="store_true", help="replace the outputs of an earlier demo in the folder")
    return parser


def _fit_kwargs(args) -> dict:
    return {
        "nu": args.nu,
        "regulariser": args.regulariser,
        "centre": args.centre,
        "weights": None if args.weights == "none" else args.weights,
        "star_check": args.star_check,
        "method": args.method,
        "solver": args.solver,
    }


def _load(args):
    from ._io import load

    return load(args.mesh, merge_vertices=getattr(args, "merge_vertices", False))


def _cmd_fit(args) -> int:
    from ._fit import fit

    if args.plot:
        _check_png(args.plot, args.force, protect=(args.mesh,))
    start = time.perf_counter()
    if args.output:
        _check_output(args, args.output, suffixes=(".npz",))
    result = fit(_load(args), args.lmax, **_fit_kwargs(args))
    if args.output:
        result.save(args.output, force=args.force)
    seconds = time.perf_counter() - start
    report = {
        "mesh": args.mesh, "n": int(len(result.radii)), "k": result.n_coefficients, "lmax": result.lmax,
        "nu": result.nu, "nu_rule": result.nu_rule, "dof": result.dof,
        "regulariser": result.regulariser, "msd": result.msd, "xsd": result.xsd,
        "radial_fold_fraction": result.radial_fold_fraction, "solver": result.solver, "method": result.method,
        "method_reason": result.method_reason, "spherical_map": result.spherical_map or None,
        "fit_seconds": result.seconds, "seconds": seconds, "output": args.output,
    }
    if args.plot:
        from .plot import plot_residuals

        plot_residuals(result, args.plot, force=args.force)
    if args.json:
        print(json.dumps({k: (None if isinstance(v, float) and v != v else v) for k, v in report.items()}))
    else:
        if result.nu_rule != "fixed":
            print(f"nu {result.nu:.6g} chosen by {result.nu_rule} (scale-free {result.nu / result.nu_scale:.3g}, "
                  f"effective dof {result.dof:.1f})")
        print(f"n {report['n']}  k {report['k']}  msd {result.msd:.6g}  xsd {result.xsd:.6g}  "
              f"time {seconds:.3f} s (fit {result.seconds:.3f} s)")
        print(_method_line(result))
    return 0


def _method_line(result) -> str:
    line = f"method {result.method} ({result.method_reason})"
    if result.is_cartesian:
        info = result.spherical_map
        d = info.get("distortion", {})
        line += (f"; map: {info.get('flipped')} flipped triangles, {info.get('holes')} holes capped, area ratio "
                 f"p5 {d.get('p5', float('nan')):.3g} p95 {d.get('p95', float('nan')):.3g} "
                 f"mean|log| {d.get('mean_abs_log', float('nan')):.3g}, {info.get('seconds', 0.0):.3f} s")
    return line


def _protect(args):
    return (args.mesh,)


def _cmd_remesh(args) -> int:
    from ._fit import fit
    from ._io import save_mesh

    _check_output(args)
    if args.plot:
        _check_png(args.plot, args.force, protect=(args.mesh,))
    original = _load(args)
    if args.report and len(getattr(original, "faces", ())):
        from . import _core
        from ._quality import report_bytes

        # Weighed before the fit: a report refused after it would waste the fit and leave its mesh.
        _core.check_memory("the quality report", report_bytes(len(original.faces), _remesh_faces(args.sphere)))
    result = fit(original, args.lmax, **_fit_kwargs(args))
    spec = dict(args.sphere)
    out = result.remesh(spec.pop("sphere"), **spec)
    save_mesh(out, args.out, force=args.force, protect=_protect(args))
    print(f"wrote {args.out}: {len(out.vertices)} vertices, {len(out.faces)} faces, "
          f"watertight={out.is_watertight}; fit msd {result.msd:.6g} xsd {result.xsd:.6g}")
    print(_method_line(result))
    if args.report:
        from ._quality import quality

        if len(getattr(original, "faces", ())):
            print(quality(original, out).summary())
        else:
            print("no quality report: the input has no faces", file=sys.stderr)
    if args.plot:
        from .plot import plot_meshes

        plot_meshes([original, out], args.plot, titles=["input", f"remesh, lmax {result.lmax}, nu {result.nu:.3g}"],
                    force=args.force)
    return 0


def _remesh_faces(spec: dict) -> int:
    """Faces of the remesh a ``--sphere`` spec asks for (icosphere 20·4^s, UV 2·n_lat·n_lon)."""
    if spec["sphere"] == "icosphere":
        return 20 * 4 ** int(spec["subdivisions"])
    return 2 * int(spec["n_lat"]) * int(spec["n_lon"])


def _check_png(path: str, force: bool, protect: tuple = ()) -> None:
    from ._io import output_target
    from .errors import MeshFileError

    if Path(path).suffix.lower() != ".png":  # plots are written as PNG whatever the name says
        raise MeshFileError(f"{path}: plots are PNG images; name the file .png")
    output_target(path, force=force, protect=protect)


def _cmd_plot(args) -> int:
    from ._fit import check_lmax, fit
    from .plot import plot_meshes, plot_residuals

    _check_png(args.out, args.force, protect=(args.mesh,))
    mesh = _load(args)
    if args.kind == "residuals":
        plot_residuals(fit(mesh, args.lmax, **_fit_kwargs(args)), args.out, force=args.force)
    else:
        try:
            degrees = [check_lmax(int(v)) for v in (args.lmax_list or str(args.lmax)).split(",")]
        except ValueError:
            raise ParameterError(f"--lmax-list {args.lmax_list!r}: use comma-separated integers") from None
        remeshes = [fit(mesh, lmax, **_fit_kwargs(args)).remesh("icosphere", subdivisions=args.subdivisions)
                    for lmax in degrees]
        plot_meshes(remeshes, args.out, titles=[f"lmax {lmax}, nu {args.nu}" for lmax in degrees], force=args.force)
    print(f"wrote {args.out}")
    return 0


def _cmd_inpaint(args) -> int:
    from ._inpaint import describe, inpaint
    from ._io import save_mesh

    _check_output(args)
    if args.remesh:
        if args.lmax is None or args.nu is None:
            raise ParameterError("--remesh needs --lmax and --nu (the whole-surface remesh has no hole to tune them on)")
        out = inpaint(_load(args), args.lmax, subdivisions=args.subdivisions, keep_input=False, **_fit_kwargs(args))
    else:
        if args.subdivisions is not None:
            raise ParameterError("--subdivisions applies to --remesh; patch mode spaces its vertices like each hole's boundary")
        kwargs = _fit_kwargs(args)
        # inpaint()'s patch mode without its Trimesh: read, patched and written as arrays,
        # the process never imports trimesh (a second) for a PLY, OBJ, OFF or STL input.
        from ._inpaint import _patch
        from ._io import load_plain

        mesh = load_plain(args.mesh, merge_vertices=args.merge_vertices)
        out = _patch(mesh, args.lmax, kwargs.pop("nu"), None, args.nu_scaled, kwargs)
        print(describe(out))
    save_mesh(out, args.out, force=args.force, protect=_protect(args))
    print(f"wrote {args.out}: {len(out.vertices)} vertices, {len(out.faces)} faces, watertight={out.is_watertight}")
    return 0


def _check_output(args, path=None, suffixes=None) -> None:
    """Refuse a bad output before the (possibly long) fit, not after it."""
    from ._io import MESH_SUFFIXES, output_target
    from .errors import MeshFileError

    target = Path(args.out if path is None else path)
    allowed = MESH_SUFFIXES if suffixes is None else suffixes
    if target.suffix.lower() not in allowed:
        raise MeshFileError(f"{target}: unknown output file type {target.suffix!r}; use one of {', '.join(allowed)}")
    output_target(target, force=args.force, protect=(args.mesh,))


def _cmd_sweep(args) -> int:
    from ._io import output_target
    from ._sweep import sweep

    if args.csv and args.plot and Path(args.csv).resolve() == Path(args.plot).resolve():
        raise ParameterError("--csv and --plot name the same file; give them different paths")
    # Before the sweep, which can take minutes: a missing folder or an existing file.
    if args.csv:
        output_target(args.csv, force=args.force, protect=(args.mesh,))
    if args.plot:
        output_target(args.plot, force=args.force, protect=(args.mesh,))
    result = sweep(_load(args), lmax=args.lmax, nu=args.nu, regulariser=args.regulariser, centre=args.centre,
                   weights=None if args.weights == "none" else args.weights)
    text = result.to_csv(args.csv, force=args.force) if args.csv else result.to_csv()
    sys.stdout.write(text)
    if args.plot:
        result.plot(args.plot, force=args.force)
    return 0


def _cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.outdir, force=args.force)
    return 0


def _cmd_batch(args) -> int:
    return run_batch_command(args)


COMMANDS = {"fit": _cmd_fit, "remesh": _cmd_remesh, "inpaint": _cmd_inpaint, "sweep": _cmd_sweep, "plot": _cmd_plot,
            "demo": _cmd_demo, "batch": _cmd_batch}


def _exit_code(error: BaseException) -> int:
    for cls, code in EXIT_CODES.items():
        if isinstance(error, cls):
            return code
    return 1


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every ``finally`` and context manager runs."""


def _on_sigterm(signum, frame) -> None:
    global _terminated
    if _terminated:  # already stopping: let the clean-up finish
        return
    _terminated = True
    raise _Terminated("terminated")


_terminated = False


def _install_sigterm_handler():
    """Turn SIGTERM into :class:`_Terminated` while the CLI runs; returns the old handler.

    Python runs signal handlers on the main thread between bytecodes, and the Rust core
    polls for them between blocks (as for Ctrl-C), so a long fit stops within a second.
    """
    global _terminated
    _terminated = False
    if threading.current_thread() is not threading.main_thread():
        return None
    try:
        return signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):  # no signals here (e.g. an embedded interpreter)
        return None


def main(argv: Optional[List[str]] = None) -> int:
    """Run the CLI; returns the exit code (also used as the console script)."""
    parser = _parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)

    def show_warning(message, category, filename, lineno, file=None, line=None):
        print(f"shrs: warning: {message}", file=sys.stderr)

    warnings.showwarning = show_warning
    previous = _install_sigterm_handler()
    try:
        return _run(args, debug)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _stopped(command: str, written: List[Path]) -> str:
    """What a stopped command leaves behind, exactly.

    A batch keeps every finished input's outputs (a rerun resumes from them). Any other
    command is all or nothing: the outputs it had completed (say the mesh, before the
    ``--report`` or ``--plot`` the signal stopped) are removed, so the same command can be
    run again without tripping over them (exit 7). Temporary files are always removed.
    """
    if command == "batch":
        return "finished inputs' outputs are kept and a rerun resumes from them; temporary files were removed"
    removed = []
    for path in written:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed.append(str(path))
    if not removed:
        return "no output was written"
    return f"removed the outputs it had written: {', '.join(removed)} (the command did not finish)"


def _run(args, debug: bool) -> int:
    from ._io import recording_outputs

    written: List[Path] = []
    try:
        with recording_outputs() as written:
            code = COMMANDS[args.command](args)
    except KeyboardInterrupt:
        # The Rust core reports any signal handler's exception as a plain KeyboardInterrupt,
        # so SIGTERM is told apart by the flag its handler set.
        if debug and not _terminated:
            raise
        what = _stopped(args.command, written)
        if _terminated:
            print(f"shrs: error: terminated (SIGTERM); {what}", file=sys.stderr)
            code = 143
        else:
            print(f"shrs: error: interrupted; {what}", file=sys.stderr)
            code = 130
    except ShrsError as error:
        if debug:
            raise
        print(f"shrs: error: {error}", file=sys.stderr)
        code = _exit_code(error)
    except (OSError, MemoryError) as error:
        if debug:
            raise
        print(f"shrs: error: {error}", file=sys.stderr)
        code = 6 if isinstance(error, MemoryError) else 3
    except Exception as error:  # a bug: one line, and how to see more
        if debug:
            raise
        print(f"shrs: error: internal error ({type(error).__name__}: {error}); rerun with --debug and report it",
              file=sys.stderr)
        code = 70
    return code


def entry() -> None:
    sys.exit(main())


if __name__ == "__main__":
    entry()
