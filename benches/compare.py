"""shrs against its peers, in one process, on the same data.

Run from the repository root (peers: ``pip install .[bench]``):

    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python benches/compare.py [--quick]

Before any time is printed, every method's coefficients, msd and xsd are checked against
shrs' on the same data (to 1e-9 relative for exact methods, to the stated tolerance for
ducc0's iterative ones); a method that disagrees is reported as such, never timed. The
result goes to docs/benchmarks.md and docs/img/scaling.png. Times are medians of a few
runs on a shared machine: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO.parent / "shared" / "meshes"

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.special  # noqa: E402

import shrs  # noqa: E402

try:
    import ducc0
except ImportError:  # pragma: no cover - a peer, not a dependency
    ducc0 = None
try:
    import pyshtools
except ImportError:  # pragma: no cover
    pyshtools = None

THREADS = 2
# The scipy peer runs on the small cases only: a least-squares QR of the augmented
# (n + k) × k system grows as (n + k)·k², minutes past the mannequin's size.
SCIPY_PEER = "scipy sph_harm_y + lstsq (gelsy)"
ROWS = []  # (case, data, method, seconds, note)
TARGETS = []  # (case, data, target, measured, met)


# ----------------------------------------------------------------------------- timing
def median_time(fn, repeat=3, budget=20.0):
    """Median wall time of fn() over up to `repeat` runs (fewer when one run is slow)."""
    times, result = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
        if sum(times) > budget:
            break
    return float(np.median(times)), result


# ----------------------------------------------------------------------------- data
def star_radius(theta, phi):
    return 1 + 0.3 * np.cos(2 * theta) * np.sin(phi) + 0.05 * np.sin(7 * theta) * np.cos(5 * phi)


def irregular_directions(level, seed=0):
    """Icosphere vertices, jittered so the sampling is irregular."""
    vertices, _ = shrs.icosphere(level)
    rng = np.random.default_rng(seed)
    edge = 1.1 / 2**level
    v = vertices + rng.normal(scale=0.3 * edge, size=vertices.shape)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    theta = np.arccos(np.clip(v[:, 2], -1, 1))
    phi = np.arctan2(v[:, 1], v[:, 0])
    return theta, phi


def points_of(theta, phi):
    r = star_radius(theta, phi)
    u = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)
    return r[:, None] * u


# ----------------------------------------------------------------------------- peers
def numpy_basis(theta, phi, lmax):
    """Real orthonormal SH (shrs' convention) by a vectorised numpy recurrence: (n, k)."""
    n = len(theta)
    x, s = np.cos(theta), np.sin(theta)
    a = np.empty((n, (lmax + 1) ** 2))
    pmm = np.full(n, 1 / np.sqrt(4 * np.pi))
    for m in range(lmax + 1):
        if m > 0:
            pmm = pmm * np.sqrt((2 * m + 1) / (2 * m)) * s
        cm, sm = (np.sqrt(2) * np.cos(m * phi), np.sqrt(2) * np.sin(m * phi)) if m else (None, None)
        p2, p1 = None, pmm
        for l in range(m, lmax + 1):
            if l == m + 1:
                p2, p1 = p1, np.sqrt(2 * m + 3) * x * p1
            elif l > m + 1:
                al = np.sqrt((4 * l * l - 1) / (l * l - m * m))
                bl = np.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
                p2, p1 = p1, al * (x * p1 - bl * p2)
            c = l * l + l
            if m == 0:
                a[:, c] = p1
            else:
                a[:, c + m] = cm * p1
                a[:, c - m] = sm * p1
    return a


def degrees_and_orders(lmax):
    """The degree l and order m of every coefficient, in shrs' order j = l² + l + m."""
    l = np.concatenate([np.full(2 * d + 1, d) for d in range(lmax + 1)])
    m = np.concatenate([np.arange(-d, d + 1) for d in range(lmax + 1)])
    return l, m


def scipy_basis(theta, phi, lmax, chunk=2048):
    """Real orthonormal SH (shrs' convention) from scipy's complex `sph_harm_y`: (n, k).

    scipy includes the Condon–Shortley phase (−1)^m, which shrs leaves out."""
    l, m = degrees_and_orders(lmax)
    scale = np.where(m == 0, 1.0, np.sqrt(2) * (-1.0) ** np.abs(m))
    a = np.empty((len(theta), len(l)))
    for start in range(0, len(theta), chunk):
        rows = slice(start, start + chunk)
        y = scipy.special.sph_harm_y(l[None, :], np.abs(m)[None, :], theta[rows, None], phi[rows, None])
        a[rows] = scale * np.where(m < 0, y.imag, y.real)
    return a


def scipy_fit(theta, phi, radii, lmax, nu):
    """scipy's least squares on the Tikhonov-augmented system [A; √(νR)] x = [b; 0]."""
    a = scipy_basis(theta, phi, lmax)
    root = np.sqrt(penalty(lmax, nu))
    penalised = np.flatnonzero(root)
    rows = np.zeros((len(penalised), a.shape[1]))
    rows[np.arange(len(penalised)), penalised] = root[penalised]
    system = np.vstack([a, rows])
    rhs = np.concatenate([radii, np.zeros(len(penalised))])
    return scipy.linalg.lstsq(system, rhs, lapack_driver="gelsy", check_finite=False)[0]


def penalty(lmax, nu, regulariser="laplace-beltrami"):
    l = degrees_and_orders(lmax)[0].astype(float)
    return nu * (l * (l + 1)) ** 2 if regulariser == "laplace-beltrami" else np.zeros_like(l)


def numpy_fit(theta, phi, radii, lmax, nu, weights=None):
    """The numpy/OpenBLAS normal equations: syrk + Cholesky."""
    a = numpy_basis(theta, phi, lmax)
    if weights is not None:
        a *= np.sqrt(weights)[:, None]
        b = np.sqrt(weights) * radii
    else:
        b = radii
    gram = scipy.linalg.blas.dsyrk(1.0, a, trans=1, lower=1)  # AᵀA, lower triangle
    gram[np.diag_indices_from(gram)] += penalty(lmax, nu)
    factor = scipy.linalg.cho_factor(gram, lower=True, overwrite_a=True, check_finite=False)
    return scipy.linalg.cho_solve(factor, a.T @ b, check_finite=False)


def numpy_evaluate(theta, phi, x, lmax, chunk=8192):
    """Matrix-free numpy evaluation (the basis in chunks of points)."""
    return np.concatenate([numpy_basis(theta[i:i + chunk], phi[i:i + chunk], lmax) @ x for i in range(0, len(theta), chunk)])


def to_ducc(x, lmax):
    """shrs' real coefficients to ducc0's complex m-major alm (Condon–Shortley phase)."""
    alm = np.zeros((lmax + 1) * (lmax + 2) // 2, dtype=np.complex128)
    i = 0
    for m in range(lmax + 1):
        for l in range(m, lmax + 1):
            c = l * l + l
            alm[i] = x[c] if m == 0 else (-1) ** m * (x[c + m] - 1j * x[c - m]) / np.sqrt(2)
            i += 1
    return alm


def from_ducc(alm, lmax):
    x = np.zeros((lmax + 1) ** 2)
    i = 0
    for m in range(lmax + 1):
        for l in range(m, lmax + 1):
            c = l * l + l
            if m == 0:
                x[c] = alm[i].real
            else:
                x[c + m] = np.sqrt(2) * (-1) ** m * alm[i].real
                x[c - m] = -np.sqrt(2) * (-1) ** m * alm[i].imag
            i += 1
    return x


def ducc_loc(theta, phi):
    return np.ascontiguousarray(np.stack([theta, np.mod(phi, 2 * np.pi)], axis=1))


def ducc_fit(theta, phi, radii, lmax, epsilon=1e-10, maxiter=200):
    out = ducc0.sht.pseudo_analysis_general(
        lmax=lmax, map=radii[None, :].astype(np.float64), loc=ducc_loc(theta, phi), spin=0,
        nthreads=THREADS, maxiter=maxiter, epsilon=epsilon,
    )
    alm, istop, iterations = out[0], out[1], out[2]
    return from_ducc(alm[0], lmax), istop, iterations


def ducc_evaluate(theta, phi, x, lmax, epsilon=1e-10):
    alm = to_ducc(x, lmax)[None, :]
    return ducc0.sht.synthesis_general(alm=alm, spin=0, lmax=lmax, loc=ducc_loc(theta, phi), epsilon=epsilon, nthreads=THREADS)[0]


def pyshtools_fit(theta, phi, radii, lmax):
    lat = 90 - np.degrees(theta)
    lon = np.degrees(np.mod(phi, 2 * np.pi))
    cilm, _ = pyshtools.expand.SHExpandLSQ(radii, lat, lon, lmax, norm=4, csphase=1)
    x = np.zeros((lmax + 1) ** 2)
    for l in range(lmax + 1):
        c = l * l + l
        x[c] = cilm[0, l, 0]
        for m in range(1, l + 1):
            x[c + m] = cilm[0, l, m]
            x[c - m] = cilm[1, l, m]
    return x


# ----------------------------------------------------------------------------- checks
def residual_stats(theta, phi, radii, x, lmax):
    fitted = shrs._core.synthesize(theta, phi, np.ascontiguousarray(x[:, None]), lmax)[:, 0]
    r = np.abs(radii - fitted)
    return r.mean(), r.max()


def agree(reference_fit, x, theta, phi, radii, lmax, tolerance):
    """Relative coefficient difference and whether coefficients, msd and xsd agree."""
    ref = reference_fit.coefficients
    diff = np.abs(x - ref).max() / np.abs(ref).max()
    msd, xsd = residual_stats(theta, phi, radii, x, lmax)
    # msd and xsd are lengths: compare them on the scale of the radii they come from.
    scale = np.abs(radii).max()
    ok = (
        diff <= tolerance
        and abs(msd - reference_fit.msd) <= tolerance * scale
        and abs(xsd - reference_fit.xsd) <= tolerance * scale
    )
    return diff, ok


def record(case, data, method, seconds, note=""):
    ROWS.append((case, data, method, seconds, note))
    print(f"  {method:<28} {seconds:9.3f} s  {note}", flush=True)


def checked(case, data, method, run, reference, theta, phi, radii, lmax, tolerance, note=""):
    """Time `run` (returning coefficients, or (coefficients, extra note)); record only if it agrees."""
    seconds, out = median_time(run)
    x, extra = out if isinstance(out, tuple) else (out, "")
    diff, ok = agree(reference, x, theta, phi, radii, lmax, tolerance)
    text = " ".join(filter(None, [note, extra, f"max coefficient difference {diff:.1e}"]))
    if not ok:
        record(case, data, method, float("nan"), f"DISAGREES ({text}); not timed")
        return None
    record(case, data, method, seconds, text)
    return seconds


def shrs_fit(points, lmax, nu, **kw):
    regulariser = "laplace-beltrami" if nu > 0 else "none"
    return shrs.fit(points, lmax, nu=nu, regulariser=regulariser, centre=(0, 0, 0), star_check="ignore", **kw)


STRETCH = {}


def target(case, data, text, measured, met):
    TARGETS.append((case, data, text, measured, "met" if met else "**missed**"))


# ----------------------------------------------------------------------------- cases
def case_evaluate(quick):
    print("evaluate, lmax 100, icosphere 7", flush=True)
    vertices, _ = shrs.icosphere(7)
    theta = np.arccos(np.clip(vertices[:, 2], -1, 1))
    phi = np.arctan2(vertices[:, 1], vertices[:, 0])
    lmax = 100
    rng = np.random.default_rng(1)
    l = np.sqrt(np.arange((lmax + 1) ** 2)).astype(int)
    x = rng.normal(size=(lmax + 1) ** 2) / (1 + l) ** 2
    x[0] = 3.0
    t_shrs, values = median_time(lambda: shrs._core.synthesize(theta, phi, np.ascontiguousarray(x[:, None]), lmax)[:, 0])
    record("evaluate lmax 100", "icosphere 7 (163,842)", "shrs (auto: torus FFT + NUFFT, tolerance 1e-13)", t_shrs)
    t_exact, exact = median_time(lambda: shrs._core.synthesize(theta, phi, np.ascontiguousarray(x[:, None]), lmax, tolerance=0.0)[:, 0])
    err = np.abs(values - exact).max() / np.abs(exact).max()
    record("evaluate lmax 100", "icosphere 7 (163,842)", "shrs exact recurrence (tolerance=0)", t_exact, f"auto route differs by {err:.1e}")
    t_loose, loose = median_time(lambda: shrs._core.synthesize(theta, phi, np.ascontiguousarray(x[:, None]), lmax, tolerance=1e-10)[:, 0])
    err = np.abs(loose - exact).max() / np.abs(exact).max()
    record("evaluate lmax 100", "icosphere 7 (163,842)", "shrs fast, tolerance 1e-10 (ducc0's ε)", t_loose, f"max difference {err:.1e}")
    ratio_ducc = float("nan")
    STRETCH["evaluate_seconds"] = t_shrs
    if ducc0 is not None:
        t_ducc, v = median_time(lambda: ducc_evaluate(theta, phi, x, lmax))
        err = np.abs(v - values).max() / np.abs(values).max()
        record("evaluate lmax 100", "icosphere 7 (163,842)", "ducc0 synthesis_general (eps 1e-10)", t_ducc, f"max difference {err:.1e}")
        ratio_ducc = t_shrs / t_ducc
        STRETCH["ducc0_evaluate_seconds"] = t_ducc
    subset = slice(None) if not quick else slice(0, 16384)
    t_np, v = median_time(lambda: numpy_evaluate(theta[subset], phi[subset], x, lmax), repeat=1)
    scale = len(theta) / len(theta[subset])
    err = np.abs(v - values[subset]).max() / np.abs(values).max()
    record("evaluate lmax 100", "icosphere 7 (163,842)", "numpy recurrence", t_np * scale, f"max difference {err:.1e}" + (" (timed on 16,384 points, scaled)" if quick else ""))
    target("evaluate, lmax 100", "icosphere 7", "≤ 2× ducc0", f"{ratio_ducc:.1f}× ducc0", ratio_ducc <= 2)
    target("evaluate, lmax 100", "icosphere 7", "≥ 200× numpy recurrence", f"{t_np * scale / t_shrs:.0f}×", t_np * scale / t_shrs >= 200)
    return theta, phi, x


def fit_case(case, data, theta, phi, lmax, nu, numpy_peer=True, ducc_peer=True, scipy_peer=False):
    print(f"{case}: {data}", flush=True)
    points = points_of(theta, phi)
    t_shrs, result = median_time(lambda: shrs_fit(points, lmax, nu))
    th, ph, radii = result.theta, result.phi, result.radii
    out = {"shrs": t_shrs}
    note = f"solver {result.solver}"
    record(case, data, "shrs", t_shrs, note)
    if numpy_peer:
        out["numpy"] = checked(case, data, "numpy normal equations", lambda: numpy_fit(th, ph, radii, lmax, nu), result, th, ph, radii, lmax, 1e-9)
    if scipy_peer:
        out["scipy"] = checked(case, data, SCIPY_PEER, lambda: scipy_fit(th, ph, radii, lmax, nu), result, th, ph, radii, lmax, 1e-9)
    if ducc_peer and ducc0 is not None:
        def run():
            x, istop, iterations = ducc_fit(th, ph, radii, lmax)
            return x, f"{iterations} iterations, istop {istop}"
        if nu == 0:
            out["ducc0"] = checked(case, data, "ducc0 pseudo_analysis_general", run, result, th, ph, radii, lmax, 1e-7)
        else:
            # ducc0 has no penalty: time its unregularised fit of the same data, checked
            # against shrs' unregularised fit.
            plain = shrs_fit(points, lmax, 0.0)
            out["ducc0"] = checked(case, data, "ducc0 pseudo_analysis_general (ν = 0)", run, plain, th, ph, radii, lmax, 1e-7)
    return out, result


def mesh_case(case, name, lmax, nu, pyshtools_peer=False, numpy_peer=True, scipy_peer=False):
    path = MESHES / name
    if not path.exists():
        print(f"{name} not found; skipped")
        return None, None
    print(f"{case}: {name}", flush=True)
    mesh = shrs.load(path)
    t_shrs, result = median_time(lambda: shrs.fit(mesh, lmax, nu=nu, star_check="ignore"))
    th, ph, radii = result.theta, result.phi, result.radii
    record(case, name, "shrs", t_shrs, f"solver {result.solver}")
    out = {"shrs": t_shrs}
    if numpy_peer:
        out["numpy"] = checked(case, name, "numpy normal equations", lambda: numpy_fit(th, ph, radii, lmax, nu), result, th, ph, radii, lmax, 1e-9)
    if scipy_peer:
        out["scipy"] = checked(case, name, SCIPY_PEER, lambda: scipy_fit(th, ph, radii, lmax, nu), result, th, ph, radii, lmax, 1e-9)
    if pyshtools_peer and pyshtools is not None:
        plain = shrs.fit(mesh, lmax, nu=0.0, regulariser="none", star_check="ignore")
        # Unregularised, this problem is ill-conditioned: pyshtools solves it by QR on A,
        # shrs through AᵀA, whose answer is only good to about κ(AᵀA)·ε. Agreement is
        # checked to that accuracy, with κ measured here, not to a fixed 1e-8.
        basis = shrs.real_sh(th, ph, lmax)
        eigenvalues = np.linalg.eigvalsh(basis.T @ basis)
        kappa = eigenvalues[-1] / eigenvalues[0]
        tolerance = max(1e-8, 10 * kappa * np.finfo(float).eps)
        out["pyshtools"] = checked(case, name, "pyshtools SHExpandLSQ (ν = 0)", lambda: pyshtools_fit(th, ph, radii, lmax), plain, th, ph, radii, lmax,
                                   tolerance, note=f"κ(AᵀA) = {kappa:.1e}, so checked to {tolerance:.0e};")
    return out, result


def peak_memory_of_fit(name, lmax, nu):
    """Peak resident memory (MB) of a fresh process that loads the mesh and fits it, and of
    one that only loads it. VmHWM starts afresh at exec, unlike ru_maxrss, which a child
    inherits from this (large) process."""
    def peak(fit):
        code = (
            "import shrs, sys; m = shrs.load(sys.argv[1]); "
            + (f"shrs.fit(m, {lmax}, nu={nu}, star_check='ignore'); " if fit else "")
            + "print([l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0])"
        )
        out = subprocess.run([sys.executable, "-c", code, str(MESHES / name)], capture_output=True, text=True, check=True)
        return float(out.stdout.split()[-1]) / 1024
    return peak(True), peak(False)


def ratio(a, b):
    return a / b if a and b else float("nan")


# ----------------------------------------------------------------------------- scaling plot
def scaling_plot(quick):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = [4, 5, 6] if quick else [4, 5, 6, 7]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), sharey=True)
    lines = []
    for ax, lmax in zip(axes, [20, 60, 100]):
        k = (lmax + 1) ** 2
        ns, series = [], {"shrs": [], "ducc0": [], "numpy": []}
        for level in levels:
            theta, phi = irregular_directions(level, seed=level)
            n = len(theta)
            if n < 1.05 * k:
                continue  # the unregularised problem is not determined enough for LSMR
            points = points_of(theta, phi)
            ns.append(n)
            t, result = median_time(lambda: shrs_fit(points, lmax, 0.0), repeat=2)
            series["shrs"].append(t)
            th, ph, radii = result.theta, result.phi, result.radii
            if ducc0 is not None:
                t, (x, _, _) = median_time(lambda: ducc_fit(th, ph, radii, lmax), repeat=2)
                _, ok = agree(result, x, th, ph, radii, lmax, 1e-6)
                series["ducc0"].append(t if ok else np.nan)
            if n * k * k <= (3e11 if quick else 1.2e12):
                t, x = median_time(lambda: numpy_fit(th, ph, radii, lmax, 0.0), repeat=1)
                _, ok = agree(result, x, th, ph, radii, lmax, 1e-9)
                series["numpy"].append(t if ok else np.nan)
            else:
                series["numpy"].append(np.nan)
            lines.append((lmax, n, series["shrs"][-1], series["ducc0"][-1] if series["ducc0"] else np.nan, series["numpy"][-1]))
            print(f"  scaling lmax {lmax} n {n}: " + ", ".join(f"{k_}={v[-1]:.3g}" for k_, v in series.items() if v), flush=True)
        for name, style in [("shrs", "o-"), ("ducc0", "s--"), ("numpy", "^:")]:
            if series[name]:
                ax.loglog(ns, series[name], style, label=name)
        ax.set_title(f"lmax {lmax}, ν = 0")
        ax.set_xlabel("points n")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("fit time (s), 2 threads")
    axes[0].legend()
    fig.tight_layout()
    out = REPO / "docs" / "img" / "scaling.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return lines


# ----------------------------------------------------------------------------- main
def versions():
    from threadpoolctl import threadpool_info

    blas = [f"{i.get('internal_api')} {i.get('version')} ({i.get('architecture')}, {i.get('num_threads')} threads)" for i in threadpool_info() if i.get("user_api") == "blas"]
    out = {
        "shrs": shrs.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "ducc0": getattr(ducc0, "__version__", "absent"),
        "pyshtools": getattr(pyshtools, "__version__", "absent"),
        "BLAS": "; ".join(blas) or "unknown",
        "python": platform.python_version(),
    }
    return out


def machine():
    model = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({model}), load average {load:.1f} at start"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="numpy evaluation on a subset, smaller scaling grid")
    parser.add_argument("--output", default=str(REPO / "docs" / "benchmarks.md"))
    args = parser.parse_args()
    if os.environ.get("OPENBLAS_CORETYPE") or os.environ.get("OPENBLAS_L2_SIZE"):
        print("note: OPENBLAS_CORETYPE/OPENBLAS_L2_SIZE are set and slow numpy; run under "
              "`env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE` for a fair numpy peer", file=sys.stderr)
    shrs.set_num_threads(THREADS)
    started = time.time()
    where = machine()
    quick = args.quick

    case_evaluate(quick)

    theta, phi = irregular_directions(7)
    big, big_fit = fit_case("fit ν = 0, lmax 60", "163,842 irregular directions", theta, phi, 60, 0.0)
    target("fit ν = 0, lmax 60", "163,842 irregular", "≤ 2× ducc0, exact to 1e-9", f"{ratio(big['shrs'], big.get('ducc0')):.1f}× ducc0", ratio(big["shrs"], big.get("ducc0")) <= 2)

    theta, phi = irregular_directions(6)
    mid, _ = fit_case("fit ν = 5e-5, lmax 100", "40,962 irregular directions", theta, phi, 100, 5e-5, numpy_peer=False)
    target("fit ν = 5e-5, lmax 100", "40,962 irregular", "≤ 3× ducc0's ν = 0 time", f"{ratio(mid['shrs'], mid.get('ducc0')):.1f}× ducc0", ratio(mid["shrs"], mid.get("ducc0")) <= 3)

    theta, phi = irregular_directions(4)
    fit_case("fit ν = 5e-5, lmax 30", "2,562 irregular directions", theta, phi, 30, 5e-5, scipy_peer=True)

    theta, phi = irregular_directions(5)
    square, _ = fit_case("fit ν = 5e-5, lmax 100, n ≈ k", "10,242 irregular directions", theta, phi, 100, 5e-5, ducc_peer=True)
    target("fit ν = 5e-5, lmax 100, n ≈ k", "10,242 irregular", "exact to 1e-9; ≥ 20× numpy", f"{ratio(square.get('numpy'), square['shrs']):.1f}× numpy", ratio(square.get("numpy"), square["shrs"]) >= 20)

    man, _ = mesh_case("fit lmax 60, ν 5e-5", "vhacd__mannequin.off", 60, 5e-5, pyshtools_peer=True, scipy_peer=True)
    if man:
        target("fit lmax 60, ν 5e-5", "mannequin (11,703)", "≥ 10× numpy", f"{ratio(man.get('numpy'), man['shrs']):.1f}×", ratio(man.get("numpy"), man["shrs"]) >= 10)
        target("fit lmax 60, ν 5e-5", "mannequin (11,703)", "≥ 50× pyshtools (ν = 0)", f"{ratio(man.get('pyshtools'), man['shrs']):.1f}×", ratio(man.get("pyshtools"), man["shrs"]) >= 50)

    small, _ = mesh_case("fit lmax 100, ν 5e-5", "igltut__bunny.off", 100, 5e-5)
    if small:
        target("fit lmax 100, ν 5e-5", "bunny (3,485; the paper's size)", "≥ 10× numpy", f"{ratio(small.get('numpy'), small['shrs']):.1f}×", ratio(small.get("numpy"), small["shrs"]) >= 10)

    igea, igea_fit = mesh_case("fit lmax 60, ν 5e-5", "derived__igea.ply", 60, 5e-5)
    if igea:
        peak, base = peak_memory_of_fit("derived__igea.ply", 60, 5e-5)
        record("fit lmax 60, ν 5e-5", "derived__igea.ply", "shrs peak memory", float("nan"), f"peak RSS {peak:.0f} MB (loading the mesh alone: {base:.0f} MB)")
        target("fit lmax 60, ν 5e-5", "igea (134,345)", "≥ 50× numpy", f"{ratio(igea.get('numpy'), igea['shrs']):.1f}×", ratio(igea.get("numpy"), igea["shrs"]) >= 50)
        target("fit lmax 60, ν 5e-5", "igea (134,345)", "peak memory ≤ 600 MB", f"{peak:.0f} MB", peak <= 600)
        t_200, fit_200 = median_time(lambda: shrs.fit(shrs.load(MESHES / "derived__igea.ply"), 200, nu=5e-5, star_check="ignore"), repeat=1)
        record("fit lmax 200, ν 5e-5", "derived__igea.ply", "shrs", t_200, f"solver {fit_200.solver} {fit_200.solver_info}")
        evaluate_ratio = STRETCH.get("evaluate_seconds", float("nan")) / STRETCH.get("ducc0_evaluate_seconds", float("nan"))
        target("stretch", "igea at lmax 200; evaluation", "fit < 10 s; evaluation faster than ducc0",
               f"fit {t_200:.2f} s; evaluation {evaluate_ratio:.2f}× ducc0", t_200 < 10 and evaluate_ratio < 1)
        import trimesh

        mesh = shrs.load(MESHES / "derived__igea.ply")
        v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
        fine = trimesh.Trimesh(v, f, process=False)
        # The ratio's two fits are timed here, in turns, so both see the same process
        # state: the 134k time above came before the numpy peer's 4 GB matrix, and a
        # fit timed right after such a peer runs measurably slower.
        coarse_times, fine_times = [], []
        for _ in range(5):
            coarse_times.append(median_time(lambda: shrs.fit(mesh, 60, nu=5e-5, star_check="ignore"), repeat=1)[0])
            t, fine_fit = median_time(lambda: shrs.fit(fine, 60, nu=5e-5, star_check="ignore"), repeat=1)
            fine_times.append(t)
        t_coarse, t_fine = float(np.median(coarse_times)), float(np.median(fine_times))
        record("fit lmax 60, ν 5e-5", f"igea subdivided ({len(v):,})", "shrs", t_fine,
               f"solver {fine_fit.solver}; the 134k fit timed in turns with it: {t_coarse:.3f} s")
        target("fit lmax 60", f"igea subdivided ({len(v):,})", "≤ 2.5× the 134k time",
               f"{t_fine / t_coarse:.2f}× (medians of 5, in turns)", t_fine / t_coarse <= 2.5)

    # Threads: the same fit and evaluation on 1 and 2 threads.
    theta, phi = irregular_directions(7)
    points = points_of(theta, phi)
    speedups = {}
    for what, run in [
        ("fit lmax 60 ν 5e-5, 163,842", lambda: shrs_fit(points, 60, 5e-5)),
        ("evaluate lmax 100, 163,842", lambda: shrs._core.synthesize(theta, phi, np.ones(((101) ** 2, 1)), 100)),
    ]:
        # In turns, so a change in the machine's load hits both thread counts alike. A
        # resize builds a new pool, and its first call was measured about 10% slower
        # (more for the short evaluation): one untimed call after each. Six rounds of
        # three: with four of two, two runs on the same build gave the evaluation 1.75
        # and 1.58, where separate processes measured 1.84–1.90.
        times = {1: [], 2: []}
        for _ in range(6):
            for threads in (1, 2):
                shrs.set_num_threads(threads)
                run()
                times[threads].append(median_time(run, repeat=3)[0])
        one, two = float(np.median(times[1])), float(np.median(times[2]))
        speedups[what] = one / two
        record("threads", what, "shrs 1 thread / 2 threads", two, f"1 thread {one:.3f} s; speed-up {one / two:.2f}")
        target("threads", what, "speed-up ≥ 1.7", f"{one / two:.2f}", one / two >= 1.7)

    lines = scaling_plot(quick)
    write_report(args.output, where, versions(), lines, time.time() - started, quick)


def write_report(path, where, vers, lines, seconds, quick):
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = [
        BEGIN,
        "## shrs against its peers",
        "",
        "Written by `benches/compare.py`" + (" (`--quick`)" if quick else "") + f" on {now} in {seconds / 60:.1f} min.",
        "Every peer ran in the same process on the same data; a time is printed only after that",
        "method's coefficients, msd and xsd matched shrs' (1e-9 relative for exact methods, 1e-7",
        "for ducc0's LSMR at ε = 1e-10). Times are medians of up to three runs, two threads.",
        "scipy (`sph_harm_y` for the basis, `lstsq` on the augmented system `[A; √(νR)]`) runs",
        "on the two small cases only: its basis costs about 1 µs a value at lmax 60 and its QR",
        "(n + k)·k², minutes past the mannequin's size.",
        "",
        f"Machine: {where}. The machine is shared with other work, so absolute times are",
        "noisy; the ratios within one run are what the targets are about.",
        "",
        "Versions: " + ", ".join(f"{k} {v}" for k, v in vers.items()) + ".",
        "",
        "## Targets",
        "",
        "| case | data | target | measured | |",
        "|---|---|---|---|---|",
    ]
    out += [f"| {c} | {d} | {t} | {m} | {ok} |" for c, d, t, m, ok in TARGETS]
    out += [
        "",
        "## All timings",
        "",
        "| case | data | method | median s | notes |",
        "|---|---|---|---|---|",
    ]
    out += [f"| {c} | {d} | {m} | {'—' if s != s else f'{s:.3f}'} | {n} |" for c, d, m, s, n in ROWS]
    out += ["", "## Scaling", "", "![fit time against n](img/scaling.png)", "", "| lmax | n | shrs s | ducc0 s | numpy s |", "|---|---|---|---|---|"]
    out += [f"| {l} | {n:,} | {a:.3f} | {b:.3f} | {c:.3f} |" for l, n, a, b, c in lines]
    out += ["", "numpy is left out where n·k² would take minutes.", "", END]
    splice(Path(path), "\n".join(out))
    print(f"wrote {path}")


BEGIN = "<!-- benches/compare.py: begin (generated; edit the script, not this section) -->"
END = "<!-- benches/compare.py: end -->"


def splice(path, section):
    """Replace the generated section of `path`, keeping everything else in the file."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + section + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


if __name__ == "__main__":
    main()
