"""Shared test fixtures: paths to the shared meshes and small generated surfaces."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
# SHRS_SHARED_MESHES points elsewhere when the checkout is not beside shared/ (a worktree).
MESHES = Path(os.environ.get("SHRS_SHARED_MESHES", REPO.parent / "shared" / "meshes"))


def shared_mesh(name: str) -> Path:
    """Path of a mesh in ../shared/meshes; skips the test when the folder is absent."""
    path = MESHES / name
    if not path.exists():
        pytest.skip(f"shared mesh {name} not found at {path}")
    return path


def fibonacci_directions(n: int, jitter: float = 0.0, seed: int = 0):
    """(theta, phi) of n near-uniform directions, optionally jittered (irregular sampling)."""
    rng = np.random.default_rng(seed)
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    theta = np.arccos(np.clip(z, -1, 1))
    phi = np.mod(np.pi * (3 - np.sqrt(5)) * np.arange(n), 2 * np.pi) - np.pi
    if jitter:
        theta = np.clip(theta + rng.normal(scale=jitter, size=n), 1e-6, np.pi - 1e-6)
        phi = phi + rng.normal(scale=jitter, size=n)
    return theta, phi


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def scipy_real_sh(theta, phi, lmax):
    """Real orthonormal SH without Condon–Shortley phase, from scipy's complex ones."""
    from scipy import special

    columns = []
    for l in range(lmax + 1):
        for m in range(-l, l + 1):
            y = special.sph_harm_y(l, abs(m), theta, phi)  # includes (-1)^m
            cs = (-1.0) ** abs(m)
            if m > 0:
                columns.append(np.sqrt(2) * cs * y.real)
            elif m < 0:
                columns.append(np.sqrt(2) * cs * y.imag)
            else:
                columns.append(y.real)
    return np.column_stack(columns)


def assert_one_line_error(done, code):
    """A CLI run that failed with exit ``code`` and one ``shrs: error:`` line (warnings
    aside), no traceback; returns that line."""
    assert done.returncode == code, (done.returncode, done.stderr)
    lines = [line for line in done.stderr.splitlines() if not line.startswith("shrs: warning:")]
    assert len(lines) == 1 and lines[0].startswith("shrs: error: "), done.stderr
    assert "Traceback" not in done.stderr
    return lines[0]
