"""The shrs exception hierarchy.

Every error shrs raises on purpose is a :class:`ShrsError`. Each subclass also inherits the
builtin a caller would naturally catch, so ``except ValueError`` keeps working:

=====================  =====================================  =========  ===============
class                  also a                                 CLI exit   raised for
=====================  =====================================  =========  ===============
``MeshError``          ``ValueError``                         3          empty, non-finite or malformed meshes, bad faces, a vertex at the centre
``MeshFileError``      ``MeshError``, ``OSError``             3          missing, unreadable or unknown mesh files
``NotStarShapedError`` ``MeshError``                          3          a mesh far from star-shaped when ``star_check="error"``
``ParameterError``     ``ValueError``                         4          out-of-range or wrongly typed parameters
``SolveError``         ``numpy.linalg.LinAlgError``           5          singular or ill-conditioned systems, non-finite results
``MemoryLimitError``   ``MemoryError``                        6          work that would exceed available memory or ``SHRS_MAX_MEMORY``
``OutputExistsError``  ``FileExistsError``                    7          refusing to overwrite an output (or the input)
``BatchError``         —                                      8          a batch finished, but some of its inputs failed
``InternalError``      ``RuntimeError``                       70         a bug in shrs; please report it
=====================  =====================================  =========  ===============

Ctrl-C raises the usual ``KeyboardInterrupt`` (CLI exit 130); the CLI stops the same way on SIGTERM (exit 143).

Two warnings flag inputs that are fitted anyway: :class:`StarShapeWarning` (the radial
function folds) and :class:`MeshQualityWarning` (degenerate faces, duplicate or unreferenced
vertices; see docs/reliability.md for what each does to a fit). A third,
:class:`UnsolvedCellsWarning`, names the cells of a sweep that had no unique fit;
:class:`InpaintWarning` says when inpainting overrode ν = 0 or left crossing faces.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ShrsError",
    "MeshError",
    "MeshFileError",
    "NotStarShapedError",
    "ParameterError",
    "SolveError",
    "MemoryLimitError",
    "OutputExistsError",
    "InternalError",
    "BatchError",
    "StarShapeWarning",
    "MeshQualityWarning",
    "UnsolvedCellsWarning",
    "InpaintWarning",
    "EXIT_CODES",
]


class ShrsError(Exception):
    """Base class of every error shrs raises on purpose."""


class MeshError(ShrsError, ValueError):
    """The mesh or point set cannot be used as given."""


class MeshFileError(MeshError, OSError):
    """A mesh file is missing, unreadable, or in an unknown format."""


class NotStarShapedError(MeshError):
    """The mesh is far from star-shaped about its centre (raised with ``star_check="error"``)."""


class ParameterError(ShrsError, ValueError):
    """A parameter is out of range or of the wrong type."""


class SolveError(ShrsError, np.linalg.LinAlgError):
    """The linear system could not be solved reliably."""


class MemoryLimitError(ShrsError, MemoryError):
    """The work would need more memory than is available or allowed."""


class OutputExistsError(ShrsError, FileExistsError):
    """An output file exists (pass ``force=True`` / ``--force``) or is the input itself."""


class InternalError(ShrsError, RuntimeError):
    """An invariant inside shrs failed: a bug."""


class BatchError(ShrsError):
    """A batch ran to the end, but some inputs failed (they are listed in its results table)."""


class StarShapeWarning(UserWarning):
    """The mesh is not star-shaped about its centre, so the radial fit folds somewhere."""


class MeshQualityWarning(UserWarning):
    """The mesh has defects that are fitted anyway but change the fit's meaning or weights."""


class UnsolvedCellsWarning(UserWarning):
    """Some cells of a sweep had no unique fit; they are NaN and the rest of the grid stands."""


class InpaintWarning(UserWarning):
    """Inpainting overrode a setting that would balloon the holes, or left crossing faces."""


#: CLI exit code of each error class (checked most specific first).
EXIT_CODES = {
    OutputExistsError: 7,
    NotStarShapedError: 3,
    MeshFileError: 3,
    MeshError: 3,
    ParameterError: 4,
    SolveError: 5,
    MemoryLimitError: 6,
    BatchError: 8,
    InternalError: 70,
    ShrsError: 1,
}
