"""Hole filling: patches that keep the input (the default), or the paper's whole-surface remesh."""

from __future__ import annotations

import warnings
from typing import Any, Optional

import numpy as np

from . import _core
from ._args import _mesh_arrays, check_lmax, check_nu, no_faces_error
from ._fit import auto_subdivisions, fit
from .errors import InpaintWarning, ParameterError, SolveError

#: Fit options that only the whole-surface mode (``keep_input=False``) uses, with the values
#: patch mode accepts (its own: radial about the area centroid, area weights). ``star_check``
#: is accepted and not needed: patch mode tests its faces for crossings itself.
_PATCH_FIXED = {"regulariser": "laplace-beltrami", "centre": "centroid", "weights": None, "method": "radial",
                "solver": "auto"}


def scale_free_nu(nu: float, n_vertices: int) -> float:
    """The scale-free ν of a raw (paper's) ν on a mesh of ``n_vertices`` vertices.

    The fit's data term ``Σ wᵢ (rᵢ − f)²`` with weights of mean 1 is about ``n / 4π`` times
    ``∫(r − f)² dΩ``, and the Laplace–Beltrami penalty is ``∫(Δf)² dΩ``, so
    ``ν_s = 4π ν / n`` weighs the two integrals alike on any vertex count.

    Parameters
    ----------
    nu : float
        The raw ν of ``(AᵀWA + νR) x = AᵀWb``, as the paper and :func:`fit` take it.
    n_vertices : int
        Vertices (data points) of the mesh it is meant for.

    Returns
    -------
    float
        ``4π ν / n``: the same smoothing on a 1k- and a 100k-vertex mesh.
    """
    return _core.scale_free_nu(float(nu), max(int(n_vertices), 0))


def inpaint(mesh: Any, lmax: Optional[int] = None, nu: Optional[float] = None, subdivisions: Optional[int] = None,
            *, keep_input: bool = True, nu_scaled: Optional[float] = None, **options: Any):
    """Close a mesh's holes.

    By default (``keep_input=True``) every input vertex and face is kept exactly, and each
    hole is closed by a patch: its boundary is the hole's loop, its new vertices are spaced
    like the loop's edges, and its shape is the SH fit of the holed surface corrected to
    meet the input with its tangent plane at the rim (docs/inpainting.md). With
    ``keep_input=False`` the fit is remeshed onto an icosphere instead (the paper's §4.4).

    Parameters
    ----------
    mesh
        As for :func:`fit`; patch mode needs faces.
    lmax : int, optional
        Degree of the fit. ``None`` (patch mode only): chosen with ν on synthetic holes cut
        beside the real ones.
    nu : float, optional
        The paper's raw ν (as for :func:`fit`). ``None`` (patch mode only): chosen on
        synthetic holes. ``0`` on a mesh with holes balloons them; patch mode warns and
        chooses instead.
    subdivisions : int, optional
        Icosphere level for ``keep_input=False``; by default the smallest with at least as
        many vertices as the input (up to level 7).
    keep_input : bool, default True
        Keep the input and add patches; ``False`` remeshes the whole surface.
    nu_scaled : float, optional
        Patch mode: the scale-free ν instead of ``nu``; the fit minimises
        ``∫(r − f)² dΩ + nu_scaled ∫(Δf)² dΩ``, the same smoothing on any vertex count
        (``nu_scaled ≈ l⁻⁴`` halves degree l). See :func:`scale_free_nu`.
    **options
        ``keep_input=False``: passed to :func:`fit`. Patch mode fits radially about the area
        centroid with area weights and accepts these options only at their defaults.

    Returns
    -------
    trimesh.Trimesh
        Patch mode: the input's vertices and faces first, then the patches';
        ``vertex_attributes["filled"]`` and ``face_attributes["filled"]`` mark the new ones,
        and ``metadata["inpaint"]`` records the holes, the settings and why they were chosen,
        watertightness, genus and faces that cross another. Otherwise a watertight genus-0
        icosphere remesh.
    """
    if not keep_input:
        if lmax is None or nu is None:
            raise ParameterError("keep_input=False needs lmax and nu (the whole-surface remesh has no hole to tune them on)")
        if nu_scaled is not None:
            raise ParameterError("nu_scaled applies to patch mode (keep_input=True); pass the raw nu")
        result = fit(mesh, lmax, nu, **options)
        level = auto_subdivisions(len(result.radii)) if subdivisions is None else subdivisions
        out = result.remesh("icosphere", subdivisions=level)
        if not out.is_watertight:
            raise SolveError("the inpainted mesh is not watertight; this should not happen, please report it")
        return out
    return _patch(mesh, lmax, nu, subdivisions, nu_scaled, options).to_trimesh()


def _patch(mesh: Any, lmax: Any, nu: Any, subdivisions: Any, nu_scaled: Any, options: dict):
    """Patch mode, as a :class:`~shrs._plain_mesh.PlainMesh` (``shrs inpaint`` writes it without trimesh)."""
    from ._plain_mesh import PlainMesh

    if subdivisions is not None:
        raise ParameterError("subdivisions applies to keep_input=False (the icosphere remesh); patch mode spaces "
                             "its vertices like the hole's boundary")
    for name, value in options.items():
        if name == "star_check":
            continue
        if name not in _PATCH_FIXED:
            raise ParameterError(f"unknown option {name!r} for inpaint")
        if value != _PATCH_FIXED[name]:
            raise ParameterError(f"{name}={value!r} applies to keep_input=False; patch mode fits radially about the "
                                 "area centroid with area weights")
    for name, value in (("nu", nu), ("nu_scaled", nu_scaled)):
        if isinstance(value, str):
            raise ParameterError(f"{name}={value!r} scores the fit on its data points only and would never see the "
                                 "holes (it chose balloons); leave nu=None to choose it on synthetic holes, or give a number")
    if nu is not None and nu_scaled is not None:
        raise ParameterError("pass nu (raw) or nu_scaled (scale-free), not both")
    vertices, faces, source = _mesh_arrays(mesh)
    if faces is None:
        raise no_faces_error(mesh, "patch-mode inpainting needs triangles to find the holes; use keep_input=False to remesh a fit of the points")
    lmax = None if lmax is None else check_lmax(lmax)
    scaled = None
    if nu_scaled is not None:
        scaled = check_nu(nu_scaled)
    elif nu is not None:
        scaled = scale_free_nu(check_nu(nu), len(vertices))
    if scaled == 0.0:
        warnings.warn("nu=0 would let the fit balloon inside the holes (no data there holds it); choosing nu on "
                      "synthetic holes instead", InpaintWarning, stacklevel=3)
        scaled = None
    result = _core.inpaint_patches(vertices, faces, lmax, scaled)
    n_in, f_in = result["input_vertices"], result["input_faces"]
    out = PlainMesh(result["vertices"], result["faces"])
    filled_v = np.zeros(len(out.vertices), dtype=np.uint8)
    filled_v[n_in:] = 1
    filled_f = np.zeros(len(out.faces), dtype=np.uint8)
    filled_f[f_in:] = 1
    out.vertex_attributes["filled"] = filled_v
    out.face_attributes["filled"] = filled_f
    settings = dict(result["settings"])
    if settings["shape"] == "sh" and lmax is not None and (nu is not None or nu_scaled is not None):
        settings["reason"] = "lmax and nu were given"
    out.metadata["inpaint"] = {
        "holes": result["holes"],
        "settings": settings,
        "centre": result["centre"],
        "msd": result["msd"],
        "watertight": result["watertight"],
        "genus": result["genus"],
        "crossing_faces": sum(h["crossing_faces"] for h in result["holes"]),
    }
    crossing = out.metadata["inpaint"]["crossing_faces"]
    if crossing:
        warnings.warn(f"{crossing} new faces still cross another face after the fairing fallback (see "
                      "metadata['inpaint']['holes'])", InpaintWarning, stacklevel=3)
    return out


def describe(mesh) -> str:
    """One paragraph on what :func:`inpaint` did, for the CLI and logs."""
    info = mesh.metadata.get("inpaint")
    if info is None:
        return "whole-surface remesh"
    s = info["settings"]
    holes = info["holes"]
    if s["shape"] == "sh":
        what = f"SH fit lmax={s['lmax']}, nu_scaled={s['nu']:.3g} (raw nu {s['raw_nu']:.3g})"
    elif s["shape"] == "fair":
        what = "fairing without the fit"
    else:
        what = "nothing to fill"
    def hole(h):
        shape = f"lmax={h['lmax']} nu_scaled={h['nu']:.3g}" if h["fill"] == "sh" else "fairing"
        why = "" if h["reason"] == s["reason"] else f": {h['reason']}"
        return f"hole {h['boundary']}-vertex loop, {h['vertices']} new vertices, {shape} ({h['chart']} chart){why}"

    lines = [f"{len(holes)} hole(s); chosen overall: {what}: {s['reason']}."] + [hole(h) for h in holes]
    lines.append(f"watertight={info['watertight']}, genus={info['genus']}, crossing new faces={info['crossing_faces']}")
    return "\n".join(lines)
