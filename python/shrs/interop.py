"""Coefficients to and from pyshtools' ``cilm`` arrays, and the per-degree power spectrum.

shrs stores real orthonormal coefficients without the Condon–Shortley phase in one vector
``x[l² + l + m]``, ``m < 0`` holding the sine terms. pyshtools stores real coefficients in
an array ``cilm`` of shape ``(2, lmax + 1, lmax + 1)``: ``cilm[0, l, m]`` multiplies
``P̄_lm(cos θ) cos(mφ)`` and ``cilm[1, l, m]`` multiplies ``P̄_lm(cos θ) sin(mφ)``, under a
normalisation (``"4pi"``, ``"ortho"``, ``"schmidt"``, ``"unnorm"``) and a phase flag
(``csphase=1``: no Condon–Shortley phase, ``-1``: with it). For ``m >= 0``::

    cilm[0, l, m] = x[l² + l + m] · s_lm        cilm[1, l, m] = x[l² + l − m] · s_lm   (m >= 1)

where ``s_lm`` is ``1`` for ``"ortho"``, ``1/√(4π)`` for ``"4pi"``, ``√(2l+1)/√(4π)`` for
``"schmidt"``, ``√((2 − δ_m0)(2l+1)(l−m)!/(l+m)!)/√(4π)`` for ``"unnorm"``, times ``(−1)^m``
when ``csphase=-1``. No pyshtools import is needed unless a ``SHCoeffs`` object is asked for.
"""

from __future__ import annotations

import math
from typing import Any, Tuple

import numpy as np

from .errors import ParameterError

NORMALISATIONS = ("4pi", "ortho", "schmidt", "unnorm")


def _check_flags(normalization: str, csphase: int) -> None:
    if normalization not in NORMALISATIONS:
        raise ParameterError(f"unknown normalization {normalization!r}; use one of {', '.join(NORMALISATIONS)}")
    if csphase not in (1, -1):
        raise ParameterError(f"csphase must be 1 (no Condon-Shortley phase) or -1 (with it), got {csphase!r}")


def _scale(lmax: int, normalization: str, csphase: int) -> np.ndarray:
    """(lmax + 1, lmax + 1) factors ``s_lm`` from our orthonormal coefficients to ``cilm``."""
    l = np.arange(lmax + 1)[:, None].astype(np.float64)
    m = np.arange(lmax + 1)[None, :].astype(np.float64)
    valid = m <= l
    if normalization == "ortho":
        scale = np.ones((lmax + 1, lmax + 1))
    elif normalization == "4pi":
        scale = np.full((lmax + 1, lmax + 1), 1 / math.sqrt(4 * math.pi))
    elif normalization == "schmidt":
        scale = np.sqrt(2 * l + 1) / math.sqrt(4 * math.pi) * np.ones_like(m)
    else:
        from math import lgamma

        log_ratio = np.vectorize(lambda a, b: lgamma(a - b + 1) - lgamma(a + b + 1) if b <= a else 0.0)(l, m)
        with np.errstate(over="ignore"):
            scale = np.sqrt((2 - (m == 0)) * (2 * l + 1) * np.exp(log_ratio)) / math.sqrt(4 * math.pi)
    if csphase == -1:
        scale = scale * (-1.0) ** m
    return np.where(valid, scale, 0.0)


def to_cilm(coefficients: Any, lmax: int, normalization: str = "4pi", csphase: int = 1) -> np.ndarray:
    """Our ``(k,)`` coefficients as a pyshtools ``cilm`` array.

    Parameters
    ----------
    coefficients : (k,) array_like of float
        ``k = (lmax + 1)²`` orthonormal coefficients, index ``l² + l + m``.
    lmax : int
    normalization : {"4pi", "ortho", "schmidt", "unnorm"}, default "4pi"
        pyshtools' normalisation (its default is ``"4pi"``).
    csphase : {1, -1}, default 1
        pyshtools' phase flag (its default 1 excludes the Condon–Shortley phase, as we do).

    Returns
    -------
    (2, lmax + 1, lmax + 1) float ndarray
        Zero where ``m > l`` and at ``cilm[1, :, 0]``.
    """
    _check_flags(normalization, csphase)
    x = np.asarray(coefficients, dtype=np.float64)
    if x.shape != ((lmax + 1) ** 2,):
        raise ParameterError(f"coefficients must have shape ({(lmax + 1) ** 2},) for lmax {lmax}, got {x.shape}")
    cilm = np.zeros((2, lmax + 1, lmax + 1))
    for l in range(lmax + 1):
        base = l * l + l
        m = np.arange(l + 1)
        cilm[0, l, : l + 1] = x[base + m]
        cilm[1, l, 1 : l + 1] = x[base - m[1:]]
    return cilm * _scale(lmax, normalization, csphase)[None]


def from_cilm(cilm: Any, normalization: str = "4pi", csphase: int = 1) -> Tuple[np.ndarray, int]:
    """A pyshtools ``cilm`` array (or ``SHCoeffs`` object) as our coefficients.

    Parameters
    ----------
    cilm : (2, L + 1, L + 1) array_like of float, or pyshtools.SHCoeffs
        For an ``SHCoeffs`` object its own normalisation and phase are used (complex
        coefficients are converted to real first) and the two flags here are ignored.
    normalization : {"4pi", "ortho", "schmidt", "unnorm"}, default "4pi"
    csphase : {1, -1}, default 1

    Returns
    -------
    coefficients : ((L + 1)²,) float ndarray
    lmax : int
    """
    if hasattr(cilm, "coeffs") and hasattr(cilm, "normalization"):
        shcoeffs = cilm
        if getattr(shcoeffs, "kind", "real") == "complex":
            shcoeffs = shcoeffs.convert(kind="real")
        normalization, csphase = shcoeffs.normalization, int(shcoeffs.csphase)
        cilm = shcoeffs.coeffs
    _check_flags(normalization, csphase)
    array = np.asarray(cilm, dtype=np.float64)
    if array.ndim != 3 or array.shape[0] != 2 or array.shape[1] != array.shape[2] or array.shape[1] < 1:
        raise ParameterError(f"cilm must have shape (2, L + 1, L + 1), got {array.shape}")
    lmax = array.shape[1] - 1
    scale = _scale(lmax, normalization, csphase)
    with np.errstate(divide="ignore", invalid="ignore"):
        ortho = np.where(scale != 0, array / np.where(scale != 0, scale, 1.0)[None], 0.0)
    x = np.zeros((lmax + 1) ** 2)
    for l in range(lmax + 1):
        base = l * l + l
        m = np.arange(l + 1)
        x[base + m] = ortho[0, l, : l + 1]
        x[base - m[1:]] = ortho[1, l, 1 : l + 1]
    return x, lmax


def power_spectrum(coefficients: Any, lmax: int) -> np.ndarray:
    """Energy per degree, ``S_l = Σ_m x_lm²`` for orthonormal coefficients.

    ``S_l = ∫ r_l(u)² dΩ`` where ``r_l`` is the degree-``l`` part of the series, so it does
    not change when the surface is rotated about its centre. pyshtools'
    ``spectrum(cilm, normalization=..., unit="per_l")`` is the mean square over the sphere,
    ``S_l / (4π)``, whatever the normalisation.

    Parameters
    ----------
    coefficients : (k,) array_like of float
    lmax : int

    Returns
    -------
    (lmax + 1,) float ndarray
    """
    x = np.asarray(coefficients, dtype=np.float64)
    if x.shape != ((lmax + 1) ** 2,):
        raise ParameterError(f"coefficients must have shape ({(lmax + 1) ** 2},) for lmax {lmax}, got {x.shape}")
    degree = np.repeat(np.arange(lmax + 1), 2 * np.arange(lmax + 1) + 1)
    return np.bincount(degree, weights=x * x, minlength=lmax + 1)
