"""SHFit: a fitted spherical-harmonic surface, evaluated, remeshed, saved and loaded."""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from . import _core
from ._args import _float_array, lengths
from ._fit_file import check_fields, check_format_version
from ._io import PathLike, atomic_path
from .errors import MeshQualityWarning, ParameterError, SolveError, StarShapeWarning
from ._spheres import _check_angles, sphere_mesh


_FORMAT_VERSION = 1


# ---------------------------------------------------------------------------------------
# the fit


class SHFit:
    """A real spherical-harmonic fit of a surface's radial function ``r(θ, φ)``.

    Attributes
    ----------
    coefficients : (k,) float ndarray
        Coefficients indexed ``j = l² + l + m``, ``k = (lmax + 1)²``; orthonormal real SH
        without the Condon–Shortley phase.
    lmax : int
        Highest degree.
    nu : float
        Regularisation weight ν (the chosen one when a rule picked it).
    nu_rule : str
        ``"fixed"`` when ν was given, else the rule that chose it (``"loo"``, ``"gcv"``, ``"lcurve"``).
    nu_grid, nu_scores : (g,) float ndarray
        The rule's curve: the ν values it scored (log-spaced) and its score at each
        (leave-one-out mean absolute residual, GCV score, or L-curve curvature); empty for
        a fixed ν.
    dof : float
        Effective degrees of freedom ``trace H`` at the chosen ν; NaN for a fixed ν.
    nu_scale : float
        ``trace(AᵀWA) / trace(R)``; ``nu / nu_scale`` is the scale-free ν (NaN for a fixed ν).
    regulariser : str
        ``"laplace-beltrami"``, ``"identity"`` or ``"none"``.
    centre : (3,) float ndarray
        The centre the radii are measured from.
    residuals : (n,) float ndarray
        ``|fitted r − r|`` per input vertex.
    signed_residuals : (n,) float ndarray
        ``r − fitted r`` per input vertex.
    msd, xsd : float
        Mean and maximum of ``residuals``.
    theta, phi, radii : (n,) float ndarray
        The input vertices' spherical coordinates about ``centre``.
    faces : (m, 3) int ndarray or None
        The input mesh's faces, for :meth:`reconstruct`.
    weights : str
        ``"none"``, ``"area"`` or ``"custom"``.
    condition_estimate : float
        The 1-norm condition number of the matrix the solver factored, estimated by
        Hager–Higham (LAPACK's ``dlacon``) from its Cholesky factor: the regularised normal
        matrix, or ``K + W⁻¹`` for ``"kernel-form"``. A lower bound, in practice within a
        factor 3. For ``"pcg"`` (no factor) the upper estimate ``κ(M)·κ(M⁻¹G)`` from its
        preconditioner and Lanczos values. (The pivot ratio it replaced said 66 where the
        truth was 1e11.)
    radial_fold_fraction, radial_fold_area_fraction : float
        Share of input faces (by count, by area) that turn their back on the centre; 0 for
        a star-shaped mesh, NaN for a point set.
    ray_multi_crossing_fraction : float
        Share of 2,000 rays from the centre that cross the input surface more than once
        (NaN for a point set or with ``star_check="ignore"``).
    solver : str
        The route that solved the system.
    solver_info : dict
        Every route: ``error_bound``, a bound on the coefficients' relative error (2-norm,
        worst component) against the exact solution of the weighted, regularised
        least-squares problem, from the points' own residual, so it includes the moment
        quadrature's rounding and the conditioning (for ``"kernel-form"`` from the penalty
        alone, rigorous but often above 1e-9); ``refinements``, the steps of iterative
        refinement (for ``"pcg"``, correction solves) taken to get there (see
        docs/performance.md, *Accuracy, end to end*). For the ``"pcg"`` route also:
        ``iterations``, ``relative_residual`` (preconditioned, recomputed at the end),
        ``condition`` (estimated condition number of the preconditioned system; both the
        worst over the components), ``cg_error_bound`` (the worst component's own product
        of the two: what CG's stop certifies for the system assembled from the moments, in
        the preconditioner's norm), ``preconditioner`` and ``fallback`` (why the dense
        solve was used instead, or ``""``).
    method : str
        ``"radial"`` (a radius per direction) or ``"spherical-map"`` (x, y, z per direction
        of a bijective map of the mesh onto the sphere; see ``docs/nonstar.md``).
    method_reason : str
        Why that method was used: ``"requested"``, or what ``method="auto"`` found.
    points : (n, 3) float ndarray
        The input vertices (spherical-map fits; empty for radial fits).
    spherical_map : dict
        Spherical-map fits: flipped triangles, area distortion, holes capped, timings.
    map_points, map_faces, map_original_faces, map_vertex_map
        Spherical-map fits: the closed welded mesh on the sphere, whose faces from
        ``map_original_faces`` on cap holes (used to mark filled regions when remeshing),
        and the welded index of each input vertex (to carry residuals onto remeshes;
        empty in files written before it was kept).

    For spherical-map fits, ``coefficients`` is ``(k, 3)`` (x, y, z), ``signed_residuals``
    is ``(n, 3)`` (input − fitted point) and ``residuals`` the 3-D distance; ``theta`` and
    ``phi`` are the map's angles and ``radii`` the distances from ``centre``.
    seconds : float
        Wall time of the fit.
    metadata : dict
        The input mesh's metadata, if any.
    """

    _ARRAYS = ("coefficients", "centre", "residuals", "signed_residuals", "theta", "phi", "radii",
               "nu_grid", "nu_scores")
    _SCALARS = (
        "lmax", "nu", "regulariser", "msd", "xsd", "weights", "condition_estimate",
        "radial_fold_fraction", "radial_fold_area_fraction", "solver", "method", "seconds",
        "nu_rule", "dof", "nu_scale", "ray_multi_crossing_fraction",
    )
    # Spherical-map fields, optional in files so older fits still load.
    _MAP_ARRAYS = {"points": (0, 3), "map_points": (0, 3), "map_faces": (0, 3), "map_vertex_map": (0,)}
    _MAP_SCALARS = {"method_reason": "requested", "map_original_faces": 0}

    #: Fields added after format 1 files were first written, with the value old files imply.
    _DEFAULTS = {"nu_grid": np.zeros(0), "nu_scores": np.zeros(0), "nu_rule": "fixed",
                 "dof": float("nan"), "nu_scale": float("nan"),
                 "ray_multi_crossing_fraction": float("nan")}

    def __init__(self, **fields: Any):
        for name in self._ARRAYS + self._SCALARS + ("faces", "metadata", "spherical_map", "solver_info"):
            setattr(self, name, fields.get(name, self._DEFAULTS.get(name)))
        for name, shape in self._MAP_ARRAYS.items():
            setattr(self, name, fields.get(name, np.zeros(shape)))
        for name, default in self._MAP_SCALARS.items():
            setattr(self, name, fields.get(name, default))
        if self.metadata is None:
            self.metadata = {}
        if self.spherical_map is None:
            self.spherical_map = {}
        if self.solver_info is None:
            self.solver_info = {}

    @property
    def is_cartesian(self) -> bool:
        """Whether this fit holds x, y, z series over a spherical map (else a radius series)."""
        return self.method == "spherical-map"

    def __repr__(self) -> str:
        return (
            f"SHFit(lmax={self.lmax}, nu={self.nu:g}, regulariser={self.regulariser!r}, "
            f"n={len(self.radii)}, msd={self.msd:.6g}, xsd={self.xsd:.6g})"
        )

    @property
    def n_coefficients(self) -> int:
        """``k = (lmax + 1)²``."""
        return (self.lmax + 1) ** 2

    def evaluate(self, theta: Any, phi: Any, tolerance: Optional[float] = None) -> np.ndarray:
        """Fitted radius at directions ``(θ, φ)``.

        Parameters
        ----------
        theta, phi : array_like of float
            Polar angle from +z and azimuth from +x, in radians; broadcast together.
        tolerance : float, optional
            ``None`` (default) picks the faster route for the size: the exact recurrence
            for small problems, the torus-FFT + NUFFT route to 1e-13 for large ones.
            ``0`` forces the exact recurrence; ``eps`` in ``[1e-13, 1)`` forces the fast
            route with error at most ``eps * ||x||_2 * sqrt(k / 4 pi)`` (see
            ``docs/performance.md``).

        Returns
        -------
        ndarray of float
            Radii with the broadcast shape of ``theta`` and ``phi``; for a spherical-map
            fit, points with that shape plus a trailing axis of 3.
        """
        try:
            t, p = np.broadcast_arrays(np.asarray(theta, dtype=np.float64), np.asarray(phi, dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"theta and phi must be numeric arrays that broadcast together: {exc}") from exc
        shape = t.shape
        t = np.ascontiguousarray(t.ravel())
        p = np.ascontiguousarray(p.ravel())
        _check_angles(t, p)
        if self.is_cartesian:
            return _core.synthesize(t, p, np.ascontiguousarray(self.coefficients), self.lmax,
                                    tolerance).reshape(shape + (3,))
        coefficients = np.ascontiguousarray(self.coefficients.reshape(-1, 1))
        return _core.synthesize(t, p, coefficients, self.lmax, tolerance)[:, 0].reshape(shape)

    def surface_points(self, directions: Any) -> np.ndarray:
        """Points on the fitted surface along directions ``u``.

        Parameters
        ----------
        directions : (V, 3) array_like of float
            Directions from :attr:`centre` (radial fits) or on the parametrisation's
            sphere (spherical-map fits); any non-zero length.

        Returns
        -------
        (V, 3) float ndarray
            ``centre + r(u)·u``, or for a spherical-map fit the fitted (x, y, z) at ``u``.
        """
        d = _float_array(directions, "directions", 2)
        if d.shape[1:] != (3,):
            raise ParameterError(f"directions must have shape (V, 3), got {d.shape}")
        usable = np.isfinite(d).all(axis=1) & (np.abs(d).max(axis=1, initial=0.0) > 0)
        if not usable.all():
            i = int(np.argmin(usable))
            raise ParameterError(f"the evaluation directions must be finite and non-zero, but direction {i} is "
                                 f"{d[i].tolist()}; pass finite non-zero (V, 3) directions")
        if self.is_cartesian:
            from ._spherical_map import cartesian_points

            return cartesian_points(self.coefficients, self.lmax, d)
        return _core.radial_surface(np.ascontiguousarray(self.coefficients), self.lmax, self.centre, d)

    @property
    def fitted_radii(self) -> np.ndarray:
        """(n,) fitted radius at each input vertex (spherical-map fits: distance from ``centre``)."""
        if self.is_cartesian:
            return lengths(self.points - self.signed_residuals - self.centre)
        return self.radii - self.signed_residuals

    def reconstruct(self):
        """The input mesh rebuilt from the fitted radii, on its own faces (the paper's Figure 4).

        Returns
        -------
        trimesh.Trimesh
            Same vertex order and faces as the input; ``vertex_attributes["residual"]``
            holds the per-vertex residual. For a point set the mesh has no faces.
        """
        import trimesh

        if self.is_cartesian:
            vertices = self.points - self.signed_residuals
        else:
            st = np.sin(self.theta)
            directions = np.column_stack([st * np.cos(self.phi), st * np.sin(self.phi), np.cos(self.theta)])
            vertices = self.centre + self.fitted_radii[:, None] * directions
        faces = self.faces if self.faces is not None else np.zeros((0, 3), dtype=np.int64)
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        mesh.vertex_attributes["residual"] = self.residuals.copy()
        return mesh

    def remesh(self, sphere: str = "icosphere", subdivisions: Optional[int] = None, n_lat: Optional[int] = None,
               n_lon: Optional[int] = None):
        """Evaluate the fitted surface on a regular sphere mesh (the paper's Figures 6 and 7).

        Parameters
        ----------
        sphere : {"icosphere", "uv"}
            The sampling mesh.
        subdivisions : int, optional
            Icosphere level: ``10·4^s + 2`` vertices (default 4). Only for ``"icosphere"``.
        n_lat, n_lon : int, optional
            UV sphere rings and points per ring (default 64 and 128). Only for ``"uv"``:
            the arguments of the other sphere are refused, not ignored.

        Returns
        -------
        trimesh.Trimesh
            A closed genus-0 mesh. ``vertex_attributes["radius"]`` holds the distance from
            ``centre``; ``"filled"`` (uint8) marks vertices over holes (for a radial fit of a
            mesh: no input triangle on their ray from the centre, see :mod:`shrs.coverage`;
            for a spherical-map fit: vertices in capped holes). Radial fits of a mesh also carry
            ``"residual"``, the input's residual interpolated (NaN where filled).
        """
        if self.is_cartesian:
            import trimesh

            directions, faces = sphere_mesh(sphere, subdivisions=subdivisions, n_lat=n_lat, n_lon=n_lon)
            return self._cartesian_remesh(trimesh, self.surface_points(directions), directions, faces)
        return self._plain_remesh(sphere, subdivisions, n_lat, n_lon, stacklevel=3).to_trimesh()

    def _plain_remesh(self, sphere: str = "icosphere", subdivisions: Optional[int] = None,
                      n_lat: Optional[int] = None, n_lon: Optional[int] = None, stacklevel: int = 2):
        """:meth:`remesh` of a radial fit as a :class:`~shrs._plain_mesh.PlainMesh` (no trimesh import)."""
        from ._plain_mesh import PlainMesh

        directions, faces = sphere_mesh(sphere, subdivisions=subdivisions, n_lat=n_lat, n_lon=n_lon)
        vertices = self.surface_points(directions)
        radius = lengths(vertices - self.centre)
        signed = np.einsum("ij,ij->i", vertices - self.centre, directions)
        if np.any(signed <= 0):
            warnings.warn(
                f"{int(np.sum(signed <= 0))} remeshed vertices have fitted radius <= 0: the surface folds "
                "through the centre there; raise nu or lower lmax",
                StarShapeWarning,
                stacklevel=stacklevel,
            )
        mesh = PlainMesh(vertices, faces)
        mesh.vertex_attributes["radius"] = radius
        mesh.vertex_attributes["signed_radius"] = signed
        from .coverage import remesh_attributes

        mesh.vertex_attributes.update(remesh_attributes(self, directions))
        mesh.metadata.update({"shrs_lmax": self.lmax, "shrs_nu": self.nu, "shrs_regulariser": self.regulariser})
        return mesh

    # -- interoperability (the conversions live in shrs.interop) ------------------------

    def to_pyshtools(self, normalization: str = "4pi", csphase: int = 1, as_shcoeffs: bool = False):
        """The coefficients as a pyshtools ``cilm`` array (or ``SHCoeffs`` object).

        Parameters
        ----------
        normalization : {"4pi", "ortho", "schmidt", "unnorm"}, default "4pi"
            pyshtools' normalisation; its default is ``"4pi"``.
        csphase : {1, -1}, default 1
            1 excludes the Condon–Shortley phase (as shrs does), -1 includes it.
        as_shcoeffs : bool, default False
            Return ``pyshtools.SHCoeffs.from_array(cilm, normalization, csphase)`` instead
            (needs pyshtools).

        Returns
        -------
        (2, lmax + 1, lmax + 1) float ndarray or pyshtools.SHCoeffs
            ``cilm[0]`` cosine and ``cilm[1]`` sine terms; the radius about :attr:`centre`.
        """
        from .interop import to_cilm

        cilm = to_cilm(self.coefficients, self.lmax, normalization, csphase)
        if not as_shcoeffs:
            return cilm
        import pyshtools

        return pyshtools.SHCoeffs.from_array(cilm, normalization=normalization, csphase=csphase)

    @classmethod
    def from_pyshtools(cls, cilm: Any, normalization: str = "4pi", csphase: int = 1,
                       centre: Sequence[float] = (0.0, 0.0, 0.0)) -> "SHFit":
        """A fit made from pyshtools coefficients, for :meth:`evaluate` and :meth:`remesh`.

        Parameters
        ----------
        cilm : (2, L + 1, L + 1) array_like of float, or pyshtools.SHCoeffs
            Real coefficients of the radius; an ``SHCoeffs`` object brings its own flags.
        normalization : {"4pi", "ortho", "schmidt", "unnorm"}, default "4pi"
        csphase : {1, -1}, default 1
        centre : (3,) array_like of float, default origin
            The point the radius is measured from.

        Returns
        -------
        SHFit
            No input samples: ``residuals`` and friends are empty, ``msd``/``xsd`` NaN.
        """
        from .interop import from_cilm

        coefficients, lmax = from_cilm(cilm, normalization, csphase)
        empty = np.zeros(0)
        nan = float("nan")
        return cls(coefficients=coefficients, lmax=lmax, nu=nan, regulariser="none",
                   centre=np.asarray(centre, dtype=np.float64).reshape(3), residuals=empty, signed_residuals=empty,
                   msd=nan, xsd=nan, theta=empty, phi=empty, radii=empty, faces=None, weights="none",
                   condition_estimate=nan, radial_fold_fraction=nan, radial_fold_area_fraction=nan,
                   solver="pyshtools", method="radial", seconds=0.0, metadata={"source": "pyshtools"})

    def power_spectrum(self) -> np.ndarray:
        """Energy per degree, ``S_l = Σ_m x_lm²``: a rotation-invariant shape descriptor.

        Returns
        -------
        (lmax + 1,) float ndarray
            See :func:`shrs.interop.power_spectrum`.
        """
        from .interop import power_spectrum

        return power_spectrum(self.coefficients, self.lmax)

    def _cartesian_remesh(self, trimesh, vertices, directions, faces):
        from ._spherical_map import SphericalMap

        if not np.all(np.isfinite(vertices)):
            raise SolveError("the remeshed surface has non-finite points; raise nu or lower lmax")
        mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        mesh.vertex_attributes["radius"] = lengths(vertices - self.centre)
        mesh.metadata.update({"shrs_lmax": self.lmax, "shrs_nu": self.nu, "shrs_regulariser": self.regulariser,
                              "shrs_method": self.method})
        if len(self.map_points) == 0 or len(self.map_faces) == 0:
            # A file from before fits kept their map: the surface is all in the coefficients,
            # but which directions were holes, and the residuals there, are not.
            warnings.warn("this spherical-map fit was saved without its map (by an older shrs), so the remesh "
                          "has no filled or residual attributes; fit the mesh again to get them",
                          MeshQualityWarning, stacklevel=3)
            return mesh
        mapping = SphericalMap(points=np.zeros((0, 3)), flipped=0, distortion={}, conformal_distortion={}, holes=0,
                               welded_points=self.map_points, faces=self.map_faces,
                               original_faces=int(self.map_original_faces), vertex_map=self.map_vertex_map,
                               iterations=0, best_iteration=0)
        face = mapping.locate(directions)
        mesh.vertex_attributes["filled"] = (face >= mapping.original_faces).astype(np.uint8)
        # Welded copies of a vertex share a position, a direction and so a residual.
        residual = np.full(len(vertices), np.nan)
        if len(self.map_vertex_map) == len(self.residuals) and len(self.map_points):
            welded = np.zeros(len(self.map_points))
            welded[np.asarray(self.map_vertex_map, dtype=np.int64)] = self.residuals
            residual = mapping.interpolate(welded, directions, face)
        mesh.vertex_attributes["residual"] = residual
        return mesh

    # -- persistence ----------------------------------------------------------------

    def save(self, path: PathLike, force: bool = False, compress: bool = False) -> Path:
        """Write the fit to an ``.npz`` file atomically; :meth:`load` reads it back exactly.

        Parameters
        ----------
        path : str or os.PathLike
            Output file; ``.npz`` is appended if missing.
        force : bool, default False
            Replace an existing file.
        compress : bool, default False
            Deflate the members. On a 130k-vertex fit that halves the file (the integer
            faces compress; the float arrays hardly do) but makes the write about 17 times
            slower (``benches/save_speed.py``), so the default stores them. Either file
            loads the same way.

        Returns
        -------
        pathlib.Path
            The file written (with ``.npz``).
        """
        return self._save(path, force, compress)

    def _save(self, path: PathLike, force: bool = False, compress: bool = False, _durable: bool = True) -> Path:
        """:meth:`save`; ``_durable=False`` leaves the fsync to a batch's :class:`~shrs._io.SyncBarrier`."""
        target = Path(path)
        if target.suffix != ".npz":
            target = target.with_name(target.name + ".npz")
        payload = {name: np.asarray(getattr(self, name)) for name in self._ARRAYS}
        payload["faces"] = self.faces if self.faces is not None else np.zeros((0, 3), dtype=np.int64)
        payload["has_faces"] = np.asarray(self.faces is not None)
        payload["format_version"] = np.asarray(_FORMAT_VERSION)
        for name in self._SCALARS:
            payload[name] = np.asarray(getattr(self, name))
        for name in self._MAP_ARRAYS:
            payload[name] = np.asarray(getattr(self, name))
        for name in self._MAP_SCALARS:
            payload[name] = np.asarray(getattr(self, name))
        payload["spherical_map_json"] = np.asarray(json.dumps(self.spherical_map))
        payload["solver_info_json"] = np.asarray(json.dumps(self.solver_info))
        payload["metadata_json"] = np.asarray(json.dumps(self.metadata, default=str))
        with atomic_path(target, force=force, durable=_durable) as tmp:
            with open(tmp, "wb") as handle:
                (np.savez_compressed if compress else np.savez)(handle, **payload)
        return target

    @classmethod
    def load(cls, path: PathLike) -> "SHFit":
        """Read a fit written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike
            An ``.npz`` file from :meth:`save`.

        Returns
        -------
        SHFit
            Equal, array for array, to the one saved.

        Raises
        ------
        MeshFileError
            If the file is missing, truncated or corrupt, not a fit, or from a newer shrs.
        """
        from .errors import MeshFileError

        p = Path(path)
        _check_fit_file(p)
        required = ["format_version", "faces", "has_faces", "metadata_json"] + [
            name for name in cls._ARRAYS + cls._SCALARS if name not in cls._DEFAULTS]
        try:
            data = np.load(p, allow_pickle=False)
        except MeshFileError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, EOFError, ValueError, OSError, ...
            raise MeshFileError(f"{p}: is truncated or corrupt ({_why(exc)}); save the fit again") from exc
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise MeshFileError(f"{p}: is not a shrs fit file (it holds a single array, not an .npz archive)")
        entry = None
        try:
            with data:
                missing = [name for name in required if name not in data.files]
                if missing:
                    shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
                    raise MeshFileError(f"{p}: is not a shrs fit file: missing keys {shown}")
                entry = "format_version"
                check_format_version(p, _scalar(p, data, "format_version"), _FORMAT_VERSION)
                present = [name for name in cls._ARRAYS + cls._SCALARS
                           if name in data.files or name not in cls._DEFAULTS]
                fields = {}
                for name in cls._ARRAYS:
                    if name in present:
                        entry = name
                        fields[name] = np.array(data[name])
                for name in cls._SCALARS:
                    if name in present:
                        entry = name
                        fields[name] = _scalar(p, data, name)
                entry = "faces"
                fields["faces"] = np.array(data["faces"]) if bool(data["has_faces"]) else None
                entry = "metadata_json"
                fields["metadata"] = json.loads(str(data["metadata_json"]))
                for name in cls._MAP_ARRAYS:
                    if name in data.files:
                        entry = name
                        fields[name] = np.array(data[name])
                for name in cls._MAP_SCALARS:
                    if name in data.files:
                        entry = name
                        fields[name] = _scalar(p, data, name)
                if "spherical_map_json" in data.files:
                    entry = "spherical_map_json"
                    fields["spherical_map"] = json.loads(str(data["spherical_map_json"]))
                if "solver_info_json" in data.files:
                    entry = "solver_info_json"
                    fields["solver_info"] = json.loads(str(data["solver_info_json"]))
        except MeshFileError:
            raise
        except Exception as exc:  # a damaged member: BadZipFile (CRC), zlib.error, EOFError, ValueError, ...
            raise MeshFileError(
                f"{p}: is truncated or corrupt (entry {entry!r} cannot be read: {_why(exc)}); save the fit again"
            ) from exc
        loaded = cls(**fields)
        check_fields(p, vars(loaded))
        loaded.lmax = int(loaded.lmax)
        loaded.map_faces = np.asarray(loaded.map_faces).astype(np.int64)
        return loaded


def _scalar(path: Path, data: Any, name: str) -> Any:
    """One field of a fit file that holds a single value, as a Python scalar."""
    from .errors import MeshFileError

    value = data[name]
    if value.shape != ():
        raise MeshFileError(f"{path}: field {name} has shape {value.shape}, expected a single value; "
                            "the file is damaged or not a shrs fit: save the fit again")
    return value.item()


def _check_fit_file(path: Path) -> None:
    """A typed error for a fit file that is missing, a folder, unreadable or no zip archive."""
    from .errors import MeshFileError

    if path.is_dir():
        raise MeshFileError(f"{path}: is a directory, not a shrs fit file; give the .npz file SHFit.save wrote")
    if not path.exists():
        raise MeshFileError(f"{path}: does not exist; check the path (SHFit.save writes .npz files)")
    try:
        with open(path, "rb") as handle:
            magic = handle.read(4)
    except OSError as exc:
        raise MeshFileError(f"{path}: cannot read it ({exc.strerror or exc})") from exc
    if not magic:
        raise MeshFileError(f"{path}: is empty, so it is truncated or corrupt; save the fit again")
    if magic != b"PK\x03\x04":
        if magic == b"\x93NUM":
            raise MeshFileError(f"{path}: is not a shrs fit file (it holds a single .npy array, not an .npz archive)")
        raise MeshFileError(f"{path}: is not a shrs fit file (not an .npz archive); give the file SHFit.save wrote")


def _why(exc: BaseException) -> str:
    """A short cause for a damaged file, without numpy's pickle advice (shrs never pickles)."""
    text = str(exc)
    if "pickle" in text.lower():
        return "an entry is not a numpy array"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
