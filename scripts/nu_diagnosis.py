"""Why GCV misses the held-out optimum: five ν curves of one fit, in numpy/scipy.

Usage: python scripts/nu_diagnosis.py MESH LMAX [SEED]   (MESH in ../shared/meshes, or
synth:N for N jittered Fibonacci directions, a known degree-15 series and i.i.d. noise)

Holds out a random 10% of the vertices (SEED, default 0, as tests/test_paper_nu.py), and
prints for each curve the minimising ν, its minimum and the ν range within 2% of it:
GCV; held-out mean |residual| (msd) and mean squared residual; exact leave-one-out of
|residual| (what nu="loo" minimises) and of the squared residual (ordinary CV). All from one
eigendecomposition of the training problem; independent of shrs's Rust code except the
basis (shrs.real_sh, itself tested against scipy).
"""
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg
import shrs
from shrs import _core

name, lmax = sys.argv[1], int(sys.argv[2])
seed = int(sys.argv[3]) if len(sys.argv) > 3 else 0
if name.startswith("synth"):
    # synthetic: known coefficients, iid noise
    n = int(name.split(":")[1])
    rng = np.random.default_rng(seed + 7)
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    theta = np.arccos(z)
    phi = np.mod(np.pi * (3 - np.sqrt(5)) * np.arange(n), 2 * np.pi) - np.pi
    theta = np.clip(theta + rng.normal(scale=0.02, size=n), 1e-6, np.pi - 1e-6)
    L = 15
    k0 = (L + 1) ** 2
    deg = np.floor(np.sqrt(np.arange(k0)))
    coef = rng.normal(size=k0) * 0.3 / (1 + deg) ** 2
    coef[0] = 10
    clean = shrs.real_sh(theta, phi, L) @ coef
    radii = clean + rng.normal(scale=0.01, size=n)
else:
    mesh = shrs.load(Path(__file__).resolve().parents[2] / "shared" / "meshes" / name)
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    radii, theta, phi = _core.spherical_coordinates(v, v.mean(axis=0))
    clean = None
N = len(radii)
test = np.random.default_rng(seed).random(N) < 0.1
train = ~test
k = (lmax + 1) ** 2
deg = np.floor(np.sqrt(np.arange(k)))
pen = (deg * (deg + 1)) ** 2
t0 = time.time()
A = shrs.real_sh(theta, phi, lmax)
Atr, Ate = A[train], A[test]
btr, bte = radii[train], radii[test]
ntr = train.sum()
# Eliminate constant column by projection in the training inner product
s = 1 / np.sqrt(pen[1:])
t = Atr[:, 0]
tau = t @ t
Ap = Atr[:, 1:] * s  # standard form columns
Pi_Ap = Ap - np.outer(t, t @ Ap) / tau
Pi_b = btr - t * (t @ btr) / tau
if ntr >= k - 1:
    S = Pi_Ap.T @ Pi_Ap
    sig, V = scipy.linalg.eigh(S)
    B = Pi_Ap @ V  # n x m: columns = sqrt(sig) * u
    keep = sig > sig.max() * 1e-13
    sig, V, B = sig[keep], V[:, keep], B[:, keep]
    U = B / np.sqrt(sig)
else:
    K = Pi_Ap @ Pi_Ap.T
    sig, U = scipy.linalg.eigh(K)
    keep = sig > sig.max() * 1e-13
    sig, U = sig[keep], U[:, keep]
    V = (Pi_Ap.T @ U) / np.sqrt(sig)
d = U.T @ Pi_b  # coordinates of projected data in left singular vectors
rss_floor = Pi_b @ Pi_b - d @ d
# test predictions: x_p(std) = V diag(sqrt(sig)/(sig+nu)) d ; const from train mean
Ate_p = Ate[:, 1:] * s
Q = Ate_p @ V  # n_te x m
qt = (t @ Ap) @ V / tau  # so that const part = (t.b - t.Ap y)/tau
tb = t @ btr / tau
lev_u2 = U ** 2  # for H_ii
print(f"{name} lmax {lmax}: n_train {ntr}, k {k}, n/k {ntr/k:.2f}, rank {len(sig)}, setup {time.time()-t0:.1f}s", flush=True)

def evaluate(nu):
    f = sig / (sig + nu)
    coef = np.sqrt(sig) / (sig + nu) * d
    pred = Ate[:, 0] * (tb - qt @ coef) + Q @ coef
    e = pred - bte
    # training residual and leverage
    fitted_proj = U @ (f * d)
    r = Pi_b - fitted_proj
    h = (t * t) / tau + lev_u2 @ f
    loo = r / (1 - h)
    dof = 1 + f.sum()
    rss = r @ r
    gcv = ntr * rss / (ntr - dof) ** 2
    out = dict(nu=nu, ho_l1=np.abs(e).mean(), ho_l2=(e ** 2).mean(), loo_l1=np.abs(loo).mean(),
               loo_l2=(loo ** 2).mean(), gcv=gcv, dof=dof, rss=rss, hmax=h.max())
    return out

lo, hi = sig.min() * 1e-2, sig.max() * 1e2
grid = np.exp(np.linspace(np.log(max(lo, hi * 1e-16)), np.log(hi), 241))
rows = [evaluate(nu) for nu in grid]
def best(key):
    vals = np.array([r[key] for r in rows])
    i = int(np.argmin(vals))
    return grid[i], vals[i], vals
print(f"  eval {time.time()-t0:.1f}s")
for key in ["gcv", "ho_l1", "ho_l2", "loo_l1", "loo_l2"]:
    nu, val, vals = best(key)
    # width of valley: range of nu with vals within 2% of min
    within = grid[vals <= val * 1.02]
    print(f"  {key:7s} argmin nu {nu:.3g}  min {val:.4g}  2%-valley [{within.min():.3g}, {within.max():.3g}]  dof {evaluate(nu)['dof']:.0f}")
# held-out L1 at the GCV nu relative to its min
g = best("gcv")[0]
e_g = evaluate(g)
for key in ["ho_l1", "ho_l2", "loo_l1"]:
    print(f"  at GCV nu: {key} = {e_g[key]:.4g} vs min {best(key)[1]:.4g} (ratio {e_g[key]/best(key)[1]:.3f})")
