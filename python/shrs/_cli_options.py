"""The fit flags every fitting command shares (``shrs fit``, ``remesh``, ``inpaint``, ``plot``, ``batch``).

Below both :mod:`shrs.cli` and :mod:`shrs.batch_cli`, so the flags, their choices and their
parsing are defined once.
"""

from __future__ import annotations

import argparse

from ._args import NU_RULES, REGULARISERS, STAR_CHECKS
from ._spherical_map import METHODS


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


def _nu(text: str):
    """``--nu``: a number, or the name of a rule that chooses ν (:data:`shrs._fit.NU_RULES`)."""
    if text in NU_RULES:
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: use a number >= 0, {', '.join(NU_RULES[:-1])} or {NU_RULES[-1]}") from None


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def add_fit_options(parser: argparse.ArgumentParser, *, star_check_default: str = "warn",
                    star_check_help: str = "", lmax_required: bool = True) -> None:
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
    lmax_required : bool, default True
        ``False`` for ``shrs inpaint``, which chooses ``--lmax`` and ``--nu`` itself
        (both then default to None).
    """
    if lmax_required:
        parser.add_argument("--lmax", type=_nonnegative_int, required=True, help="highest SH degree L (k = (L+1)^2 coefficients)")
        parser.add_argument("--nu", type=_nu, default=0.0,
                            help="regularisation weight nu >= 0 (default 0: least squares), or "
                                 f"{' / '.join(NU_RULES)} to choose it")
    else:
        parser.add_argument("--lmax", type=_nonnegative_int, default=None,
                            help="highest SH degree L (default: chosen on synthetic holes; --remesh needs it)")
        parser.add_argument("--nu", type=_float, default=None,
                            help="the paper's raw regularisation weight nu >= 0 (default: chosen on synthetic holes; "
                                 "--remesh needs it)")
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
