"""The time step from the body (pmpar.stability) against dense eigensolves.

The dense tangent stiffness is assembled here independently of the code's
kernels: bonds found by a brute-force (nearest-image) search of the lattice
sites, forces and stiffnesses from the numpy law formulas of
:class:`pmpar.materials.BondLaw` (``-dF/dr`` by its own formula and checked
against a finite difference of ``F``), contacts and rigid-body contacts from
their definitions, each pair's block the Hessian of its potential. Its
largest eigenvalue (``numpy.linalg.eigvalsh`` of ``M^-1/2 K M^-1/2`` over the
free particles) is what :func:`pmpar.stability.lambda_max` must bound from
above, within 2 %.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import ROOT, SCRIPTS, run_mpi
from helpers import contact_pairs, make_sim

from pmpar import kernels, stability

R0 = 0.01
D_FCC = R0 * math.sqrt(2.0 / 3.0)

MATERIALS = """
[[material]]
name = "stiff"
density = 2400.0
law = "linear"
E = 3.0e10
r_t = 1.5
r_c = 0.5
[[material]]
name = "gfrp"
density = 1900.0
law = "lj"
p = 7
q = 14
E = 2.0e10
r_c = 0.5
[[material]]
name = "soft"
density = 1100.0
law = "lj"
p = 3
q = 5
E = 3.0e8
"""


def _deck(kind, size, periodic="[]", extra=""):
    """Three layers across x: linear (45 %), Eq. 1 (7, 14) (30 %), Eq. 1 (3, 5) (the rest)."""
    tail = ", -1.0" * (2 if kind == "fcc" else 1)
    w = size[0]
    regions = "".join(
        f'[[region]]\nmaterial = "{m}"\nshape = "box"\n'
        f"min = [{a!r}{tail}]\nmax = [{b!r}{tail.replace('-', '')}]\n"
        for m, a, b in (
            ("stiff", 0.0, 0.45 * w),
            ("gfrp", 0.45 * w, 0.75 * w),
            ("soft", 0.75 * w, 2.0),
        )
    )
    return f"""
[lattice]
kind = "{kind}"
spacing = {R0}
size = {list(size)}
periodic = {periodic}
{MATERIALS}
{regions}
[contact]
enabled = true
[run]
steps = 1
{extra}
"""


def _bonds(sim):
    """Bonded pairs (a < b, positions' rows) by brute force on the reference sites."""
    st = sim.store
    x0 = st.x0
    dx = x0[:, None, :] - x0[None, :, :]
    dx = sim.lattice.min_image(dx)
    r = np.linalg.norm(dx, axis=2)
    r0 = sim.lattice.r0
    a, b = np.nonzero(np.triu(np.abs(r - r0) < 1e-6 * r0, 1))
    return a, b


def _min_image(sim, d):
    return sim.lattice.min_image(d) if sim.lattice.periodic else d


def _pair_block(n, kn, g):
    """Hessian of a pair potential: ``kn n n^T + g (I - n n^T)``, ``g = -F/r``."""
    nn = np.outer(n, n)
    return kn * nn + g * (np.eye(len(n)) - nn)


def _stiffness_checked(law, r):
    k = float(law.stiffness(r))
    h = 1e-6 * r
    fd = -(float(law.force(r + h)) - float(law.force(r - h))) / (2 * h)
    assert k == pytest.approx(fd, rel=1e-5, abs=1e-6 * law.S0)
    return k


def _pair_terms(sim, broken=frozenset()):
    """Every intact bond and active contact of the owned rows, by brute force:
    ``(i, j, d, k_n, g, contact)`` with ``d = x_i - x_j`` (nearest image) and the
    pair block ``k_n n n^T + g (I - n n^T)``, ``g = -F/r``."""
    st = sim.store
    n = st.n_owned
    x = st.x[:n]
    gid = st.gid[:n]
    a, b = _bonds(sim)
    bonded = set()
    for i, j in zip(a, b, strict=True):
        key = (min(gid[i], gid[j]), max(gid[i], gid[j]))
        if key in broken:
            continue
        bonded.add(key)
        dv = _min_image(sim, x[i] - x[j])
        r = float(np.linalg.norm(dv))
        law = sim.laws[sim.pair_law[st.mat[i], st.mat[j]]]
        yield i, j, dv, _stiffness_checked(law, r), -float(law.force(r)) / r, False
    if not sim.contact.enabled:
        return
    dc = sim.contact.distance * sim.lattice.r0
    for i in range(n):
        for j in range(i + 1, n):
            key = (min(gid[i], gid[j]), max(gid[i], gid[j]))
            if key in bonded:
                continue
            dv = _min_image(sim, x[i] - x[j])
            r = float(np.linalg.norm(dv))
            if r < dc:
                k = sim.contact.stiffness * sim.laws[sim.pair_law[st.mat[i], st.mat[j]]].S0
                yield i, j, dv, k, -k * (dc - r) / r, True  # F = k (dc - r)


def _rigid_terms(sim):
    """Rigid-body contacts: ``(i, n, delta, rho, body)`` of every owned row inside a body."""
    st = sim.store
    x = st.x[: st.n_owned]
    for ld in sim.loads:
        if not hasattr(ld, "R"):
            continue
        for i in range(len(x)):
            dv = _min_image(sim, x[i] - ld.X) * ld.mask
            rho = float(np.linalg.norm(dv))
            if 0 < rho < ld.R:
                yield i, dv / rho, ld.R - rho, rho, ld


def dense_K(sim, broken=frozenset()):
    """The tangent stiffness (n d x n d) [N/m], the active contacts and rigid contacts."""
    st = sim.store
    n, d = st.n_owned, st.x.shape[1]
    K = np.zeros((n * d, n * d))
    n_contacts = 0
    for i, j, dv, kn, g, contact in _pair_terms(sim, broken):
        blk = _pair_block(dv / np.linalg.norm(dv), kn, g)
        si, sj = slice(i * d, i * d + d), slice(j * d, j * d + d)
        K[si, si] += blk
        K[sj, sj] += blk
        K[si, sj] -= blk
        K[sj, si] -= blk
        n_contacts += contact
    n_rigid = 0
    for i, nv, delta, rho, ld in _rigid_terms(sim):
        # phi = K delta^3 / 3, delta = R - rho: phi' = -K delta^2, phi'' = 2 K delta
        nn = np.outer(nv, nv)
        blk = 2 * ld.K * delta * nn - ld.K * delta**2 / rho * (np.diag(ld.mask * 1.0) - nn)
        K[i * d : i * d + d, i * d : i * d + d] += blk
        n_rigid += 1
    return K, n_contacts, n_rigid


def dense_lambda(sim, broken=frozenset()):
    """Largest eigenvalue of M^-1 K over the free particles, assembled independently."""
    st = sim.store
    n, d = st.n_owned, st.x.shape[1]
    K, n_contacts, n_rigid = dense_K(sim, broken)
    free = np.repeat(st.bc[:n] < 0, d)
    s = 1.0 / np.sqrt(np.repeat(sim.mass_of_mat[st.mat[:n]], d))
    A = (s[:, None] * K * s[None, :])[np.ix_(free, free)]
    assert np.allclose(A, A.T, rtol=0, atol=1e-9 * np.abs(A).max())
    return float(np.linalg.eigvalsh(A)[-1]), n_contacts, n_rigid


def _break_across(sim, axis, at):
    """Break every bond crossing the plane ``x[axis] = at`` (both ends); return their gid pairs."""
    st = sim.store
    n = st.n_owned
    y = st.x[:, axis]  # (before any displacement: the sites, ghosts too)
    broken = set()
    for i in range(n):
        for s in range(st.state.shape[1]):
            if st.state[i, s] != kernels.INTACT:
                continue
            j = st.nbr[i, s]
            if (y[i] - at) * (y[j] - at) < 0:
                st.state[i, s] = kernels.BROKEN
                broken.add((min(st.gid[i], st.gid[j]), max(st.gid[i], st.gid[j])))
    return broken


def _prepare(sim, compress=1.0, axis=1, jitter=0.0, cut=None):
    """Rebuild, break bonds across a plane, compress along ``axis`` and jitter (serial)."""
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    broken = _break_across(sim, axis, cut) if cut is not None else frozenset()
    x = st.x[:n]
    c = x[:, axis].mean()
    x[:, axis] = c + compress * (x[:, axis] - c)
    if jitter:
        rng = np.random.default_rng(7)
        x += jitter * R0 * rng.uniform(-1, 1, size=x.shape)
    sim._need_rebuild = True
    return broken


FIXED_BOTTOM = """
[[boundary]]
kind = "fixed"
shape = "box"
min = [-1.0, -1.0{z0}]
max = [1.0, 0.004{z1}]
"""
FIXED_BOTTOM_2D = FIXED_BOTTOM.format(z0="", z1="")
FIXED_BOTTOM_3D = FIXED_BOTTOM.format(z0=", -1.0", z1=", 1.0")

SUPPORT = """
[[load]]
kind = "support"
shape = "circle"
radius = 0.03
position = [0.05, 0.1045]
"""

CASES = {
    # name: (kind, size, periodic, extra, prepare kwargs)
    "tri_rest": ("triangular", (0.12, 0.08), "[]", "", {}),
    "tri_compressed_contacts": (
        "triangular", (0.12, 0.08), "[]", FIXED_BOTTOM_2D,
        dict(compress=0.95, jitter=0.02, cut=0.04),
    ),
    "tri_stretched": ("triangular", (0.12, 0.08), "[]", "", dict(compress=1.03, jitter=0.01)),
    "tri_support": (
        "triangular", (0.12, 0.08), "[]", SUPPORT, dict(compress=0.98, jitter=0.01, cut=0.03)
    ),
    "tri_periodic_x": (
        "triangular", (0.2, 0.06), '["x"]', "", dict(compress=0.96, jitter=0.02, cut=0.03)
    ),
    "fcc_rest": ("fcc", (0.05, 0.05, 0.05), "[]", "", {}),
    "fcc_compressed_contacts": (
        "fcc", (0.05, 0.05, 0.05), "[]", FIXED_BOTTOM_3D,
        dict(compress=0.95, jitter=0.02, cut=0.025),
    ),
    "fcc_periodic_z": (
        "fcc", (0.05, 0.05, 12 * D_FCC), '["z"]', "", dict(compress=0.96, jitter=0.02, cut=0.025)
    ),
}  # fmt: skip


def dense_local_bound(sim, broken=frozenset()):
    """``lambda_loc`` of pmpar.stability's docstring, assembled independently (per row).

    ``lambda_max(sum_b 2 A_b^+ + R_i^+) / m_i`` of each free row, with
    ``A_b^+ = kn^+ n n^T + g^+ (I - n n^T)`` of every bond and active contact of
    the row and ``R_i^+ = 2 K delta n n^T`` of a rigid contact.
    """
    st = sim.store
    n, d = st.n_owned, st.x.shape[1]
    B = np.zeros((n, d, d))
    for i, j, dv, kn, g, _ in _pair_terms(sim, broken):
        blk = 2.0 * _pair_block(dv / np.linalg.norm(dv), max(kn, 0.0), max(g, 0.0))
        B[i] += blk
        B[j] += blk
    for i, nv, delta, _, ld in _rigid_terms(sim):
        B[i] += 2 * ld.K * delta * np.outer(nv, nv)
    free = st.bc[:n] < 0
    top = np.full(n, np.nan)
    top[free] = np.linalg.eigvalsh(B[free])[:, -1] / sim.mass_of_mat[st.mat[:n]][free]
    return top  # per row [1/s^2], NaN for held rows


def _break_after_the_build(sim, broken):
    """Break the intact bonds across the mid-plane x = const after a rebuild, handing the
    pairs to contact as a step does (the lists' pairs broken since the build)."""
    sim.rebuild()
    st = sim.store
    n = st.n_owned
    y = st.x[:, 0]
    at = 0.5 * (y[:n].min() + y[:n].max())
    rows, partners = [], []
    for i in range(n):
        for s in range(st.state.shape[1]):
            j = st.nbr[i, s]
            if st.state[i, s] == kernels.INTACT and (y[i] - at) * (y[j] - at) < 0:
                st.state[i, s] = kernels.BROKEN
                rows.append(i)
                partners.append(j)
                broken.add((min(st.gid[i], st.gid[j]), max(st.gid[i], st.gid[j])))
    sim._add_contact_pairs(np.array(rows, dtype=np.int64), np.array(partners, dtype=np.int64))
    return broken


@pytest.mark.parametrize("case", list(CASES))
def test_local_bound_is_the_per_row_blocks(case):
    # the per-particle bound that caps the estimate and decides the re-estimates, row
    # by row, against the same sum of positive pair blocks assembled here; with bonds
    # broken since the contact lists were built (the merged walk)
    kind, size, periodic, extra, prep = CASES[case]
    sim = make_sim(_deck(kind, size, periodic, extra))
    broken = set(_prepare(sim, **prep))
    n_broken = len(broken)
    broken = _break_after_the_build(sim, broken)
    assert len(broken) > n_broken  # (their pairs' contact: the bond kernels', in the slots)
    want = dense_local_bound(sim, broken)
    n = sim.store.n_owned
    op = stability.Tangent(sim, products=False)
    # (the closed-form 3x3 eigenvalue is up to ~2e-9 high on an isotropic block at
    # rest, where numpy's eigvalsh is exact; the dense test below holds the maximum
    # to never below)
    for i in range(n):
        one = np.zeros(n, dtype=np.bool_)
        one[i] = sim.store.bc[i] < 0  # (as local_bound passes it: held rows are not free)
        got = op.local_bound(one)
        if np.isnan(want[i]):
            assert got == 0.0  # a held row takes no part
        else:
            assert got == pytest.approx(want[i], rel=1e-8), i
    assert stability.local_bound(sim) == pytest.approx(np.nanmax(want), rel=1e-8)


@pytest.mark.parametrize("case", list(CASES))
def test_lambda_max_bounds_the_dense_eigenvalue_within_two_percent(case):
    kind, size, periodic, extra, prep = CASES[case]
    sim = make_sim(_deck(kind, size, periodic, extra))
    assert len(set(sim.store.mat.tolist())) == 3  # linear + two Eq. 1 layers
    broken = _prepare(sim, **prep)
    lam, n_contacts, n_rigid = dense_lambda(sim, broken)
    est = stability.estimate(sim)
    if prep.get("cut") is not None and prep.get("compress", 1.0) < 1.0:
        assert n_contacts > 0  # the broken pairs closed into contact
    if "support" in case:
        assert n_rigid > 0
    if "fixed" in extra:
        assert np.count_nonzero(sim.store.bc >= 0) > 5  # held rows, dropped
    assert est.ritz <= lam * (1 + 1e-9)  # Ritz values are inside the spectrum
    assert est.local >= lam * (1 - 1e-12)  # the per-particle bound is rigorous
    assert stability.local_bound(sim) == est.local
    assert lam <= est.lam <= 1.02 * lam, (est, lam)
    assert est.converged and est.products <= 100
    # other start vectors (a premature stop is what could put it below)
    for seed in range(1, 6):
        est = stability.estimate(sim, seed=seed)
        assert lam <= est.lam <= 1.02 * lam, (seed, est, lam)


def test_tangent_apply_is_the_dense_matrix():
    """K u of the kernel equals the dense assembly's, row by row (a body with contacts)."""
    kind, size, periodic, extra, prep = CASES["tri_periodic_x"]
    sim = make_sim(_deck(kind, size, periodic, SUPPORT.replace("0.05, 0.1045", "0.1, 0.0745")))
    _prepare(sim, **prep)
    op = stability.Tangent(sim)
    st = sim.store
    n, d = st.n_owned, 2
    u = np.random.default_rng(1).normal(size=(n, d)) * R0
    out = np.empty((n, d))
    op.apply(u, out)
    assert contact_pairs(sim) > 0 and len(op.r_rows) > 0
    K, _, _ = dense_K(sim, _broken_pairs(sim))
    np.testing.assert_allclose(out.ravel(), K @ u.ravel(), rtol=1e-9, atol=1e-9 * np.abs(out).max())


def _broken_pairs(sim):
    st = sim.store
    rows, slots = np.nonzero(st.state[: st.n_owned] == kernels.BROKEN)
    j = st.nbr[rows, slots]
    g = st.gid
    return {(min(g[a], g[b]), max(g[a], g[b])) for a, b in zip(rows, j, strict=True)}


def test_retrofit_wall_reduced_copy_against_dense():
    """jobs/wall_retrofit.toml, 0.3 m high at r0 = 1 cm (1278 particles, all four materials).

    At t = 0 the body's limit is more than 2.5x the lattice bound (the issue's
    target); compressed by 5 % through the thickness (Eq. 1 layers stiffen) the
    estimate still bounds the dense eigenvalue within 2 %.
    """
    from mpi4py import MPI

    from pmpar import deck as deckmod
    from pmpar.sim import Simulation

    d = deckmod.load(
        ROOT / "jobs" / "wall_retrofit.toml", ["lattice.size=[0.36, 0.3]", "lattice.spacing=0.01"]
    )
    sim = Simulation(d, MPI.COMM_SELF, log=None)
    assert len(np.unique(sim.store.mat)) == 4
    assert stability.dt_limit_from_body(sim) > 2.5 * sim.dt_limit
    sim = Simulation(d, MPI.COMM_SELF, log=None)
    x = sim.store.x
    x[:, 0] = 0.18 + 0.95 * (x[:, 0] - 0.18)
    est = stability.estimate(sim)
    lam, _, _ = dense_lambda(sim)
    assert lam <= est.lam <= 1.02 * lam
    assert est.dt_limit > 2.5 * sim.dt_limit


LINEAR = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.2, 0.15]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[material]]
name = "light"
density = 400.0
law = "linear"
E = 1.0e9
r_t = 1.5
[[region]]
material = "light"
shape = "box"
min = [0.0, 0.0]
max = [0.05, 1.0]
[initial]
random_velocity = 1e-3
seed = 3
[run]
steps = 1
"""


LAYERS = _deck("triangular", (0.12, 0.08), extra="[initial]\nrandom_velocity = 1e-3\nseed = 3")


@pytest.mark.parametrize("text", [LINEAR, LAYERS], ids=["linear", "linear_lj_layers"])
def test_leapfrog_stability_at_the_body_limit(text):
    """0.95 of the body's limit stays bounded, 1.1 of it blows up.

    Two linear materials of different mass, or the three layers (linear and
    two Eq. 1 laws, interface bonds), at amplitudes where K is constant. On
    the layers the lattice bound of :func:`pmpar.sim.stability` is more than
    twice as strict: the body limit is the real one.
    """

    def run(factor):
        sim = make_sim(text)
        sim.dt = factor * stability.dt_limit_from_body(sim)
        for _ in range(400):
            sim.step()
        return np.abs(sim.store.v).max()

    sim = make_sim(text)
    est = stability.estimate(sim)
    lam, _, _ = dense_lambda(sim)
    assert lam <= est.lam <= 1.02 * lam
    if text is LAYERS:
        assert est.dt_limit > 2.0 * sim.dt_limit
    assert run(0.95) < 1e-2
    assert run(1.1) > 1e3


@pytest.mark.mpi
@pytest.mark.parametrize("kind", ["tri", "fcc"])
def test_lambda_max_bitwise_on_1_2_3_ranks(kind):
    """Three layers with broken bonds, contacts and a periodic axis, cut into 1, 2 and 3 slabs."""
    values = []
    for n in (1, 2, 3):
        r = run_mpi(n, [str(SCRIPTS / "stability_ranks.py"), kind], timeout=240)
        assert r.returncode == 0, r.stderr[-3000:]
        line = [ln for ln in r.stdout.splitlines() if ln.startswith("lam ")]
        assert len(line) == 1, r.stdout
        values.append(line[0])
    assert values[0] == values[1] == values[2], values


def test_tridiagonal_top_is_lapack():
    """The QL solver of the Lanczos matrix against numpy's eigh (random, split and graded)."""
    rng = np.random.default_rng(0)
    for k in (1, 2, 3, 10, 60):
        for case in range(6):
            a = rng.normal(size=k) * 10.0 ** (case - 2)
            b = np.abs(rng.normal(size=k - 1)) * (0.0 if case == 4 else 10.0 ** (case - 2))
            T = np.diag(a) + np.diag(b, 1) + np.diag(b, -1)
            w, V = np.linalg.eigh(T)
            theta, z_last = stability.tridiagonal_top(a, b)
            assert theta == pytest.approx(w[-1], rel=1e-13, abs=1e-13 * np.abs(w).max())
            if k == 1 or w[-1] - w[-2] > 1e-6 * np.abs(w).max():
                assert z_last == pytest.approx(abs(V[-1, -1]), rel=1e-8, abs=1e-12)


def test_estimate_leaves_the_run_unchanged():
    """Estimates at the start and between rebuilds do not change a run by a bit."""

    text = LAYERS.replace("random_velocity = 1e-3", "random_velocity = 200.0")
    dt = 0.5 * stability.dt_limit_from_body(make_sim(text))

    def run(estimate_at):
        sim = make_sim(text)
        sim.dt = dt
        for k in range(60):
            if k in estimate_at:
                x = sim.store.x[: sim.store.n_owned].copy()
                stability.estimate(sim, max_steps=12)
                assert np.array_equal(sim.store.x[: sim.store.n_owned], x)
            sim.step(want_energy=k % 7 == 0)
        return sim

    a, b = run(()), run((0, 23, 41))
    assert (b.n_rebuilds, b.n_refreshes) == (a.n_rebuilds, a.n_refreshes)
    assert a.n_rebuilds + a.n_refreshes > 2  # list updates on the way
    assert np.array_equal(a.store.x[: a.store.n_owned], b.store.x[: b.store.n_owned])
    assert np.array_equal(a.store.v, b.store.v)


def test_a_body_that_blew_up_is_an_error():
    from pmpar.errors import RunError

    sim = make_sim(LINEAR)
    sim.store.x[3, 0] = np.nan
    with pytest.raises(RunError, match="not finite at step 0"):
        stability.estimate(sim)


def test_the_cheap_block_bound_is_never_below_the_closed_form():
    # local_bound_rows skips the eigenvalue of a row whose _sym_top_above cannot pass
    # the maximum so far: it must never be below _sym_top, bit for bit, on blocks
    # isotropic, near it, of rank one, indefinite, and with NaN
    from pmpar.stability import _sym_top, _sym_top_above

    rng = np.random.default_rng(5)
    blocks = []
    for _ in range(4000):
        q, _r = np.linalg.qr(rng.normal(size=(3, 3)))
        kind = rng.integers(4)
        if kind == 0:  # isotropic, up to a rounding-sized spread
            lam = rng.uniform(1.0, 2.0) * (1.0 + 1e-15 * rng.normal(size=3))
        elif kind == 1:  # rank one
            lam = np.array([rng.uniform(0.1, 10.0), 0.0, 0.0])
        elif kind == 2:  # positive semi-definite
            lam = rng.uniform(0.0, 10.0, size=3)
        else:  # indefinite
            lam = rng.normal(size=3)
        a = (q * lam) @ q.T * 10.0 ** rng.integers(-6, 12)
        blocks.append((a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2]))
    blocks.append((2.0, 0.0, 0.0, 2.0, 0.0, 2.0))  # exactly isotropic
    for b in blocks:
        for three in (True, False):
            assert _sym_top_above(three, *b) >= _sym_top(three, *b), (three, b)
    nan = (np.nan, 0.0, 0.0, 1.0, 0.0, 1.0)
    assert np.isnan(_sym_top_above(True, *nan)) and np.isnan(_sym_top(True, *nan))
    # near isotropic (the bulk of a lattice) the bound is tight
    iso = (3.0, 1e-3, 0.0, 3.0, 0.0, 3.0 + 1e-3)
    assert _sym_top_above(True, *iso) < 1.001 * _sym_top(True, *iso)
