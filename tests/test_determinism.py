"""The same input gives the same bits: on 1, 2 and 7 threads, twice in a row, and from four
Python threads calling at once (issue 17, item 5).

Sizes are chosen so that each route takes its parallel paths: the exact batched adjoint with
many runs of batches (lmax 10, 60,000 points), the fast adjoint's spread and torus (lmax 30
and 40), faer's parallel GEMM and Cholesky (the kernel form at 3,000 points). Before the
reductions were made order-fixed, the moment route differed by 4e-14 between two calls on
two threads, and the kernel form by 1e-12 between one and two threads.
"""

from __future__ import annotations

import concurrent.futures

import numpy as np
import pytest
import trimesh

import shrs


def cloud(n, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    r = 1 + 0.2 * v[:, 0] ** 2 + 0.1 * v[:, 1] * v[:, 2] + 0.02 * np.sin(9 * v[:, 2])
    return v * r[:, None]


BIG = cloud(60_000, seed=1)
MID = cloud(3_000, seed=2)


def on_threads(threads, make):
    before = shrs.get_num_threads()
    try:
        shrs.set_num_threads(threads)
        return make()
    finally:
        shrs.set_num_threads(before)


def fingerprint(fit):
    return np.concatenate([fit.coefficients.ravel(), fit.residuals.ravel(), [fit.msd, fit.xsd, fit.condition_estimate]])


def assert_same_bits(results):
    first = results[0]
    for other in results[1:]:
        # Same bits, not merely close: compare the raw 64-bit patterns.
        assert other.shape == first.shape
        np.testing.assert_array_equal(other.view(np.uint64), first.view(np.uint64))


ROUTES = [
    ("normal-equations", BIG, 10, 1e-4),
    ("gram-moments", BIG, 10, 1e-4),
    ("gram-moments", BIG, 30, 1e-4),
    ("pcg", BIG, 40, 1e-4),
    ("kernel-form", MID, 60, 1e-3),
    ("auto", BIG, 10, 1e-4),
]


@pytest.mark.parametrize("solver, points, lmax, nu", ROUTES, ids=[f"{r[0]}-{r[2]}" for r in ROUTES])
def test_every_route_gives_the_same_bits_on_1_2_and_7_threads(solver, points, lmax, nu):
    runs = [on_threads(t, lambda: shrs.fit(points, lmax, nu=nu, solver=solver)) for t in (1, 2, 7, 2)]
    assert len({fit.solver for fit in runs}) == 1
    assert_same_bits([fingerprint(fit) for fit in runs])


@pytest.mark.parametrize("rule", ["gcv", "loo", "lcurve"])
def test_the_nu_rules_give_the_same_bits_on_1_2_and_7_threads(rule):
    runs = [on_threads(t, lambda: shrs.fit(MID, 20, nu=rule)) for t in (1, 2, 7, 2)]
    assert len({fit.nu for fit in runs}) == 1
    assert_same_bits([fingerprint(fit) for fit in runs])


def test_the_spherical_map_fit_gives_the_same_bits_on_1_2_and_7_threads():
    v, faces = (np.asarray(a) for a in shrs.icosphere(4))
    # Not star-shaped about the centroid: a long lobe along +x.
    bumped = v * (1 + 1.5 * np.clip(v[:, :1], 0, None) ** 4)
    mesh = trimesh.Trimesh(bumped, faces, process=False)
    runs = [on_threads(t, lambda: shrs.fit(mesh, 20, nu=1e-4, method="spherical-map")) for t in (1, 2, 7)]
    assert_same_bits([fingerprint(fit) for fit in runs])


def test_four_python_threads_at_once_give_the_serial_bits():
    cases = [("gram-moments", BIG, 10, 1e-4), ("pcg", BIG, 40, 1e-4), ("kernel-form", MID, 60, 1e-3), ("auto", MID, 20, "gcv")]
    serial = [fingerprint(shrs.fit(p, lmax, nu=nu, solver=s)) for s, p, lmax, nu in cases]
    with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
        for _ in range(2):
            futures = [pool.submit(shrs.fit, p, lmax, nu=nu, solver=s) for s, p, lmax, nu in cases]
            for want, future in zip(serial, futures):
                assert_same_bits([want, fingerprint(future.result())])


def fast_sh_fingerprint(lmax=60, seed=4):
    # The fast synthesis and adjoint (spread, torus FFTs) at a tolerance that keeps them
    # on the fast route whatever the size heuristics say.
    theta = np.arccos(np.clip(BIG[:, 2] / np.linalg.norm(BIG, axis=1), -1, 1))
    phi = np.arctan2(BIG[:, 1], BIG[:, 0])
    rng = np.random.default_rng(seed)
    coefficients = rng.normal(size=((lmax + 1) ** 2, 2))
    values = rng.normal(size=(len(theta), 2))
    synthesis = shrs._core.synthesize(theta, phi, coefficients, lmax, 1e-12)
    adjoint = shrs._core.adjoint(theta, phi, values, lmax, 1e-12)
    exact = shrs._core.adjoint(theta, phi, values, 20, 0.0)
    return np.concatenate([synthesis.ravel(), adjoint.ravel(), exact.ravel()])


def test_the_fast_transforms_give_the_same_bits_on_1_2_and_7_threads():
    assert_same_bits([on_threads(t, fast_sh_fingerprint) for t in (1, 2, 7, 2)])


def mapped_mesh():
    v, faces = (np.asarray(a) for a in shrs.icosphere(3))
    return trimesh.Trimesh(v * (1 + 1.5 * np.clip(v[:, :1], 0, None) ** 4), faces, process=False)


# Every route, every nu rule, the spherical map and the bare fast transforms, all at once.
CONCURRENT = [
    ("normal-equations", lambda: fingerprint(shrs.fit(BIG, 10, nu=1e-4, solver="normal-equations"))),
    ("gram-moments", lambda: fingerprint(shrs.fit(BIG, 10, nu=1e-4, solver="gram-moments"))),
    ("gram-moments fast adjoint", lambda: fingerprint(shrs.fit(BIG, 30, nu=1e-4, solver="gram-moments"))),
    ("pcg", lambda: fingerprint(shrs.fit(BIG, 40, nu=1e-4, solver="pcg"))),
    ("kernel-form", lambda: fingerprint(shrs.fit(MID, 60, nu=1e-3, solver="kernel-form"))),
    ("gcv", lambda: fingerprint(shrs.fit(MID, 20, nu="gcv"))),
    ("loo", lambda: fingerprint(shrs.fit(MID, 20, nu="loo"))),
    ("lcurve", lambda: fingerprint(shrs.fit(MID, 20, nu="lcurve"))),
    ("spherical-map", lambda: fingerprint(shrs.fit(mapped_mesh(), 15, nu=1e-4, method="spherical-map"))),
    ("fast transforms", fast_sh_fingerprint),
]


@pytest.mark.parametrize("threads", [2, 7])
def test_four_python_threads_on_every_route_give_the_serial_bits(threads):
    # Serial on one thread is the reference: the concurrent calls share a pool of
    # `threads`, so this also checks the pool size does not leak into the bits.
    serial = [on_threads(1, run) for _, run in CONCURRENT]

    def all_at_once():
        with concurrent.futures.ThreadPoolExecutor(max_workers=4) as pool:
            return list(pool.map(lambda case: case[1](), CONCURRENT))

    for name, want, got in zip([c[0] for c in CONCURRENT], serial, on_threads(threads, all_at_once)):
        assert got.shape == want.shape, name
        assert np.array_equal(got.view(np.uint64), want.view(np.uint64)), name
