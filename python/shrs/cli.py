"""The ``shrs`` command.

Every failure prints one line, ``shrs: error: …``, and exits with the code of its error
class (see :data:`shrs.errors.EXIT_CODES`; 2 is a usage error, 130 an interrupt, 143 a
SIGTERM, as a batch scheduler sends at a time limit). ``--debug`` shows the traceback instead.
Both signals stop the work the same way, so partial outputs' temporary files are removed.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import List, Optional

from ._fit import NU_RULES, REGULARISERS, STAR_CHECKS
from ._spherical_map import METHODS
from .errors import EXIT_CODES, ParameterError, ShrsError, StarShapeWarning


def _sphere_spec(text: str) -> dict:
    """Parse ``icosphere:S`` or ``uv:NLATxNLON``, checked as the remesh will check them (so a
    bad level fails before the fit, not after it)."""
    from ._fit import check_subdivisions, check_uv

    kind, _, rest = text.partition(":")
    try:
        if kind == "icosphere":
            return {"sphere": "icosphere", "subdivisions": check_subdivisions(int(rest) if rest else 4)}
        if kind == "uv":
            n_lat, _, n_lon = rest.lower().partition("x")
            n_lat, n_lon = check_uv(int(n_lat), int(n_lon))
            return {"sphere": "uv", "n_lat": n_lat, "n_lon": n_lon}
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"{text!r}: use icosphere:S (e.g. icosphere:4) or uv:NLATxNLON (e.g. uv:64x128)")


def _centre(text: str):
    if text in ("centroid", "area"):
        return text
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: use centroid, area or X,Y,Z")
    return values


def _nonnegative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    return value


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line, like every other shrs error (exit code 2)."""

    def error(self, message: str):
        self.exit(2, f"shrs: error: {message} (usage: {self.prog} --help)\n")


def _nu(text: str):
    """``--nu``: a number, or the name of a rule that chooses ν (:data:`shrs._fit.NU_RULES`)."""
    if text in NU_RULES:
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: use a number >= 0, {', '.join(NU_RULES[:-1])} or {NU_RULES[-1]}") from None


def add_fit_options(parser: argparse.ArgumentParser, *, star_check_default: str = "warn",
                    star_check_help: str = "") -> None:
    """Add the options of a fit (``--lmax``, ``--nu``, ..., ``--method``, ``--solver``) to ``parser``.

    One definition for ``shrs fit``, ``remesh``, ``inpaint``, ``plot`` and ``shrs batch``,
    so the flags, their choices and their parsing are the same everywhere.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        A command's parser, or a parent parser.
    star_check_default : {"warn", "error", "ignore"}, default "warn"
        The default of ``--star-check`` (``shrs batch`` records the figure instead: ignore).
    star_check_help : str, optional
        Appended to ``--star-check``'s help.
    """
    parser.add_argument("--lmax", type=_nonnegative_int, required=True, help="highest SH degree L (k = (L+1)^2 coefficients)")
    parser.add_argument("--nu", type=_nu, default=0.0,
                        help="regularisation weight nu >= 0 (default 0: least squares), or "
                             f"{' / '.join(NU_RULES)} to choose it")
    parser.add_argument("--regulariser", default="laplace-beltrami",
                        help=f"{REGULARISERS[0]} (default), {', '.join(REGULARISERS[1:-1])} or {REGULARISERS[-1]}")
    parser.add_argument("--centre", type=_centre, default="centroid", help="centroid (default), area, or X,Y,Z")
    parser.add_argument("--weights", choices=["none", "area"], default="none", help="per-vertex weights (default none)")
    others = ", ".join(c for c in STAR_CHECKS if c != star_check_default)
    parser.add_argument("--star-check", choices=list(STAR_CHECKS), default=star_check_default,
                        help=f"when the mesh is far from star-shaped: {star_check_default} (default), {others}"
                             f"{star_check_help}")
    parser.add_argument("--method", choices=list(METHODS), default="radial",
                        help="radial (default: radius along rays from the centre), spherical-map (x, y, z over a "
                             "bijective map onto the sphere; for genus-0 meshes that are not star-shaped), or auto")
    parser.add_argument("--solver", default="auto",
                        help="auto (default: the fastest exact route for the problem's size) or a route by name, "
                             "as listed under shrs.fit's solver")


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

    p = sub.add_parser("inpaint", parents=[common, fit_opts, out_opts], help="close a mesh's holes by remeshing its fit")
    p.add_argument("mesh", help="input mesh")
    p.add_argument("out", help="output mesh, watertight")
    p.add_argument("--subdivisions", type=_nonnegative_int, default=None,
                   help="icosphere level (default: enough vertices to match the input, at most 7)")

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

    from .batch_cli import add_batch_parser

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
        _check_png(args.plot, args.force)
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
        _check_png(args.plot, args.force)
    original = _load(args)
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


def _check_png(path: str, force: bool) -> None:
    from ._io import check_output_folder
    from .errors import MeshFileError, OutputExistsError

    if Path(path).suffix.lower() != ".png":  # plots are written as PNG whatever the name says
        raise MeshFileError(f"{path}: plots are PNG images; name the file .png")
    if Path(path).exists() and not force:
        raise OutputExistsError(f"{path}: already exists; pass --force to replace it")
    check_output_folder(Path(path))


def _cmd_plot(args) -> int:
    from ._fit import check_lmax, fit
    from .plot import plot_meshes, plot_residuals

    _check_png(args.out, args.force)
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
    from ._fit import inpaint
    from ._io import save_mesh

    _check_output(args)
    out = inpaint(_load(args), args.lmax, subdivisions=args.subdivisions, **_fit_kwargs(args))
    save_mesh(out, args.out, force=args.force, protect=_protect(args))
    print(f"wrote {args.out}: {len(out.vertices)} vertices, {len(out.faces)} faces, watertight={out.is_watertight}")
    return 0


def _check_output(args, path=None, suffixes=None) -> None:
    """Refuse a bad output before the (possibly long) fit, not after it."""
    from ._io import MESH_SUFFIXES, _same_file, check_output_folder
    from .errors import MeshFileError, OutputExistsError

    target = Path(args.out if path is None else path)
    allowed = MESH_SUFFIXES if suffixes is None else suffixes
    if target.suffix.lower() not in allowed:
        raise MeshFileError(f"{target}: unknown output file type {target.suffix!r}; use one of {', '.join(allowed)}")
    if _same_file(target, Path(args.mesh)):
        raise OutputExistsError(f"{target}: refusing to overwrite the input file; choose another output path")
    if target.exists() and not args.force:
        raise OutputExistsError(f"{target}: already exists; pass --force to replace it")
    check_output_folder(target)


def _cmd_sweep(args) -> int:
    from ._sweep import sweep

    from ._io import _same_file
    from .errors import OutputExistsError
    if args.csv and args.plot and Path(args.csv).resolve() == Path(args.plot).resolve():
        raise ParameterError("--csv and --plot name the same file; give them different paths")

    for path in (args.csv, args.plot):
        if path and _same_file(Path(path), Path(args.mesh)):
            raise OutputExistsError(f"{path}: refusing to overwrite the input file; choose another output path")
        if path and Path(path).exists() and not args.force:
            raise OutputExistsError(f"{path}: already exists; pass --force to replace it")
    result = sweep(_load(args), lmax=args.lmax, nu=args.nu, regulariser=args.regulariser, centre=args.centre,
                   weights=None if args.weights == "none" else args.weights)
    text = result.to_csv(args.csv, force=args.force) if args.csv else result.to_csv()
    sys.stdout.write(text)
    if args.plot:
        result.plot(args.plot, force=args.force)
    return 0


def _cmd_demo(args) -> int:
    from .demo import run_demo

    run_demo(args.outdir)
    return 0


def _cmd_batch(args) -> int:
    from .batch_cli import run

    return run(args)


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


def _run(args, debug: bool) -> int:
    try:
        code = COMMANDS[args.command](args)
    except KeyboardInterrupt:
        # The Rust core reports any signal handler's exception as a plain KeyboardInterrupt,
        # so SIGTERM is told apart by the flag its handler set.
        if debug and not _terminated:
            raise
        if _terminated:
            print("shrs: error: terminated (SIGTERM); partial outputs were removed", file=sys.stderr)
            code = 143
        else:
            print("shrs: error: interrupted", file=sys.stderr)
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
