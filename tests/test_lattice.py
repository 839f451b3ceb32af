"""Lattice geometry: counts, coordination, bond lengths, FCC stacking, elastic constants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pmpar.lattice import Lattice


def _all_sites(lat):
    ic = lat.sites(0, 0, 10**9)
    return ic, lat.positions(ic)


def _neighbour_counts(lat, ic, x):
    key = lat.key(ic)
    srt = np.argsort(key)
    ks = key[srt]
    cnt = np.zeros(len(ic), dtype=int)
    for off in lat.offsets:
        kq = lat.key(ic + off)
        p = np.minimum(np.searchsorted(ks, kq), len(ks) - 1)
        hit = ks[p] == kq
        j = srt[p[hit]]
        np.testing.assert_allclose(np.linalg.norm(x[hit] - x[j], axis=1), lat.r0, rtol=1e-12)
        cnt += hit
    return cnt


def test_triangular_count_and_coordination():
    r0, n, rows = 0.01, 20, 11
    h = r0 * math.sqrt(3) / 2
    lat = Lattice("triangular", r0, (n * r0, (rows - 1) * h), (0.0, 0.0), r0)
    ic, x = _all_sites(lat)
    # even rows hold n+1 sites (x = 0..n r0), odd rows n (x = r0/2 .. (n-1/2) r0)
    assert len(ic) == ((rows + 1) // 2) * (n + 1) + (rows // 2) * n
    cnt = _neighbour_counts(lat, ic, x)
    interior = np.all((x > 1.5 * r0) & (x < np.array(lat.size) - 1.5 * r0), axis=1)
    assert interior.any() and np.all(cnt[interior] == 6)
    assert cnt.max() == 6


def _fcc_reference(r0, size, flip):
    """FCC points from the conventional cubic cell, rotated: [1-10] -> x, [111] -> z.

    ``flip`` mirrors y, which swaps ABC and ACB stacking (both are FCC).
    """
    a = math.sqrt(2) * r0
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    ex = np.array([1, -1, 0]) / math.sqrt(2)
    ez = np.array([1, 1, 1]) / math.sqrt(3)
    ey = np.cross(ez, ex) * (-1 if flip else 1)
    R = np.stack([ex, ey, ez])
    m = int(4 * max(size) / a) + 4
    g = np.arange(-m, m + 1)
    cells = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pts = (cells[:, None, :] + basis[None]).reshape(-1, 3) * a
    p = pts @ R.T
    eps = 1e-9 * r0
    inside = np.all((p >= -eps) & (p <= np.array(size) + eps), axis=1)
    return p[inside]


def test_fcc_is_abc_stacked_close_packed_and_matches_cubic_fcc():
    r0 = 1.0
    size = (6.0, 5.0, 4.5)
    lat = Lattice("fcc", r0, size, (0.0, 0.0, 0.0))
    ic, x = _all_sites(lat)
    a = x[np.lexsort(np.round(x.T[::-1], 6))]
    same = []
    for flip in (False, True):
        ref = _fcc_reference(r0, size, flip)
        b = ref[np.lexsort(np.round(ref.T[::-1], 6))]
        same.append(len(b) == len(a) and np.allclose(a, b, atol=1e-9))
    assert any(same), "not the point set of a rotated cubic FCC lattice"
    # layer spacing r0 sqrt(6)/3 and row spacing r0 sin 60 (Eq. 7)
    zs = np.unique(np.round(x[:, 2], 9))
    np.testing.assert_allclose(np.diff(zs), r0 * math.sqrt(6) / 3, rtol=1e-8)
    cnt = _neighbour_counts(lat, ic, x)
    interior = np.all((x > 1.5) & (x < np.array(size) - 1.5), axis=1)
    assert interior.any() and np.all(cnt[interior] == 12)


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_slabs_partition_the_sites(kind):
    size = (0.1, 0.08) if kind == "triangular" else (0.05, 0.04, 0.04)
    lat = Lattice(kind, 0.01, size, (0.0,) * len(size), 0.01)
    allk = np.sort(lat.key(lat.sites(0, 0, 10**9)))
    for axis in range(lat.dim):
        n = int(lat.n_planes[axis])
        parts = [lat.key(lat.sites(axis, a, a + 3)) for a in range(0, n, 3)]
        np.testing.assert_array_equal(np.sort(np.concatenate(parts)), allk)


def test_triangular_elastic_constants_closed_form():
    k, r0, t = 2.0, 1.0, 0.5
    lat = Lattice("triangular", r0, (10, 10), (0, 0), t)
    ec = lat.elastic_constants(k)
    C = ec["C"]
    # 2D triangular spring lattice: C11 = 3 sqrt3 k / 4, C12 = C66 = sqrt3 k / 4 (per thickness)
    assert C[0, 0, 0, 0] == pytest.approx(3 * math.sqrt(3) * k / 4 / t)
    assert C[0, 0, 1, 1] == pytest.approx(math.sqrt(3) * k / 4 / t)
    assert C[0, 1, 0, 1] == pytest.approx(math.sqrt(3) * k / 4 / t)
    # plane Poisson ratio 1/3 (the paper's remark after Eq. 5), E = 2k/(sqrt3 t)
    assert C[0, 0, 1, 1] / C[0, 0, 0, 0] == pytest.approx(1 / 3)
    assert ec["E_bar"] == pytest.approx(2 * k / (math.sqrt(3) * t))


def test_fcc_elastic_constants_closed_form():
    k, r0 = 3.0, 1.0
    lat = Lattice("fcc", r0, (10, 10, 10), (0, 0, 0))
    ec = lat.elastic_constants(k)
    # cubic axes are rotated here; the invariants are: bulk modulus (C11+2C12)/3 with
    # C11 = 2k/a, C12 = C44 = k/a (a = sqrt2 r0), and E along <110> = 2k/a
    a = math.sqrt(2) * r0
    C = ec["C"]
    bulk = np.einsum("iijj->", C) / 9
    assert bulk == pytest.approx((2 * k / a + 2 * k / a) / 3)
    assert ec["E_bar"] == pytest.approx(2 * k / a)


@pytest.mark.parametrize("kind", ["triangular", "fcc"])
def test_highest_mode_bounds_a_finite_body(kind):
    """omega_max^2 = c k/m of the bulk bounds the stiffness of a finite body and is reached."""
    size = (0.12, 0.1) if kind == "triangular" else (0.06, 0.05, 0.05)
    lat = Lattice(kind, 0.01, size, (0.0,) * len(size), 0.01)
    ic, x = _all_sites(lat)
    d = lat.dim
    n = len(ic)
    key = lat.key(ic)
    srt = np.argsort(key)
    ks = key[srt]
    K = np.zeros((n * d, n * d))
    for off in lat.offsets:
        kq = lat.key(ic + off)
        p = np.minimum(np.searchsorted(ks, kq), n - 1)
        hit = np.nonzero(ks[p] == kq)[0]
        for i in hit:
            j = srt[p[i]]
            e = (x[j] - x[i]) / lat.r0
            b = np.outer(e, e)
            K[i * d : (i + 1) * d, i * d : (i + 1) * d] += b
            K[i * d : (i + 1) * d, j * d : (j + 1) * d] -= b
    lam = np.linalg.eigvalsh(K).max()
    c = lat.max_omega2_factor()
    assert c == pytest.approx(6.0 if kind == "triangular" else 8.0, rel=1e-9)
    assert lam <= c * (1 + 1e-9)
    assert lam >= 0.9 * c
