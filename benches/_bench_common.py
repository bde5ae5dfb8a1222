"""Helpers shared by the end-to-end benches (load_speed, save_speed, pipeline_speed)."""

from __future__ import annotations

import time

import numpy as np

import shrs


def best_of(repeats: int, call) -> float:
    """The fastest of ``repeats`` timed calls: on a shared machine noise only adds time."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return min(times)


def bumpy_sphere(n_vertices: int):
    """(vertices, faces) of a watertight UV sphere of about ``n_vertices`` vertices with
    random radial bumps (5%, seed 0)."""
    n_lat = max(4, int(np.sqrt(n_vertices / 2)))
    vertices, faces = shrs.uv_sphere(n_lat, 2 * n_lat)
    rng = np.random.default_rng(0)
    return vertices * (1.0 + 0.05 * rng.standard_normal(len(vertices)))[:, None], faces
