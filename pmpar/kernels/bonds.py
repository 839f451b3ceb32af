"""Bond forces with breaking: the push and pull kernels, and bonds across a periodic boundary.

* :func:`bond_forces_push`: rows in increasing id compute each bond among
  them once (Newton's third law), the regular runs by vectorised loops
  (:mod:`pmpar.kernels.runs`), optionally with the leapfrog fused in;
* :func:`bond_forces_pull`: every bond of a row computed at this end (the
  rows next to ghosts);
* :func:`wrap_bond_forces`: the bonds across a periodic boundary (``WRAP``
  slots, :func:`wrap_rows`), added last.

Forces are Eq. 15, Eq. 1 or the softening law (:mod:`pmpar.kernels.laws`)
along the bond (Eq. 5). A broken bond's slot still names the pair: with
``contact`` the kernels sum its contact ``F = k (d_c - r)`` there, where the
pair is closer than ``d_c`` (from the step the bond breaks in on; the
contact lists hold the other pairs). Both give bitwise the same force on
every row whichever rows push and which pull: see the comment on the order
of the sum above :func:`_make_bond_kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .laws import _G, _H, _KIND, _P, _Q, _R0, _RC, _RP, _RT, _S0, _fail_energy, _force, _phi
from .leapfrog import _advance, _watched
from .runs import (
    _SCRATCH,
    _TERMS,
    RUN_MAX,
    _advance_rows2,
    _advance_rows3,
    _run_breaks2,
    _run_breaks3,
    _run_sum2,
    _run_sum3,
    _run_terms2,
    _run_terms2_lj,
    _run_terms2_soft,
    _run_terms3,
    _run_terms3_lj,
    _run_terms3_soft,
    bond_runs,
)
from .separation import _sep_into
from .state import BROKEN_NOW, INTACT, WRAP, _broken

# Order of the sum: each bond once ("push"), or at both endpoints ("pull").
# The force on particle i is summed over its bonds in a fixed order: first
# the *backward* bonds (partner with a smaller global id) in increasing
# partner id, then the *forward* bonds in slot order. Global
# ids are ordered like the lattice coordinates (pmpar.lattice), so "backward"
# and "increasing partner id" are properties of the slot alone; see
# Lattice.slot_order. Two ways to evaluate the same sum:
#
# * push (bond_forces_push): rows in increasing id compute their forward
#   bonds once and add -F to the partner's row (Newton's third law). Partners
#   therefore receive their backward terms in increasing id, before their own
#   forward terms: exactly the order above.
# * pull (bond_forces_pull): a row computes every bond itself, in that order.
#
# The term a bond adds to its two endpoints is c*(x_i - x_j) and
# c*(x_j - x_i) with the same c (r^2 is the same sum of the same squares), so
# push and pull give bitwise the same force. A broken bond adds its pair's
# contact term in the same place and the same way (c = k (d_c - r) / r, zero
# beyond d_c), so that holds for it too. (The separation is written out in
# each loop: a tuple-returning helper made numba's loops 3x slower.) That is
# what lets a rank push over the rows that need no ghost (while ghost
# positions are in flight) and pull over the rest, and still get what one rank
# would get.


def _make_bond_kernels(D):
    """Compile pull and push for dimension ``D`` (2 or 3)."""
    Z = 6 if D == 2 else 12  # slots (fixed trip counts: the slot loops unroll)
    ZH = Z // 2  # backward or forward slots

    @njit(cache=True, error_model="numpy")
    def pull(x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, order, forward, dc,
             cfac):  # fmt: skip
        d = D  # a compile-time constant: no dimension tests in the loops
        # one material: the law's constants in registers (the table could alias f)
        single = pair_law.shape[0] == 1
        rt1, rc1 = laws[0, _RT], laws[0, _RC]
        linear1 = single and laws[0, _KIND] == 0.0
        S01, r01 = laws[0, _S0], laws[0, _R0]
        dc2 = dc * dc  # contact over broken bonds (dc = 0: none)
        z = Z
        pe = 0.0
        pe_c = 0.0
        e_broken = 0.0
        n_broken = 0
        n_slots = 0
        for i in range(lo, hi):
            # f holds the external forces (loads) already: bonds add to them
            fi0 = f[i, 0]
            fi1 = f[i, 1]
            fi2 = f[i, 2] if d == 3 else 0.0
            mi = mat[i]
            # own position in registers (the compiler cannot prove f does not alias x)
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if d == 3 else 0.0
            for t in range(z):
                s = order[t]
                st = state[i, s]
                intact = st == INTACT
                if not (intact or (_broken(st) and dc2 > 0.0)):
                    continue
                j = nbr[i, s]
                if j < 0:
                    continue  # a broken bond whose partner is beyond the halo
                law = 0 if single else pair_law[mi, mat[j]]
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                r2 = d0 * d0 + d1 * d1
                d2 = 0.0
                if d == 3:
                    d2 = xi2 - x[j, 2]
                    r2 += d2 * d2
                r = math.sqrt(r2)
                rt = rt1 if single else laws[law, _RT]
                rc = rc1 if single else laws[law, _RC]
                if intact and (r > rt or r < rc):
                    state[i, s] = BROKEN_NOW
                    n_slots += 1
                    if forward[s]:
                        n_broken += 1
                        e_broken += _fail_energy(law, r, laws)
                    intact = False  # contact takes the pair over in this step
                if not intact:
                    if r2 < dc2 and r2 > 0.0:  # contact (docs/deck.md, [contact])
                        k = cfac * laws[law, _S0]
                        c = k * (dc - r) / r
                        fi0 += c * d0
                        fi1 += c * d1
                        fi2 += c * d2
                        if want_energy and forward[s]:
                            pe_c += 0.5 * k * (dc - r) * (dc - r)
                    continue
                if linear1:
                    c = -S01 * (r - r01) / r  # Eq. 15, Eq. 5: F along r_ij / r_ij
                else:
                    c = _force(law, r, laws) / r  # Eq. 5
                fi0 += c * d0
                fi1 += c * d1
                fi2 += c * d2
                if want_energy and forward[s]:
                    pe += _phi(law, r, laws)
            f[i, 0] = fi0
            f[i, 1] = fi1
            if d == 3:
                f[i, 2] = fi2
        return pe, n_broken, e_broken, n_slots, pe_c

    @njit(cache=True, error_model="numpy")
    def push(
        x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, pull_rows, backward, fwd,
        opposite, starts, offs, order, vec, span, run_law, T, X_ORG, D2, fuse, v, mass_of_mat, dt,
        bc, bc_vel, x_ref, x_org, hold, everyone, exact, dc, cfac,
    ):  # fmt: skip
        d = D
        max_disp2 = 0.0
        w_ext = 0.0
        # one material: the law's constants in registers (the table could alias f)
        single = pair_law.shape[0] == 1
        rt1, rc1 = laws[0, _RT], laws[0, _RC]
        linear1 = single and laws[0, _KIND] == 0.0
        S01, r01 = laws[0, _S0], laws[0, _R0]
        dc2 = dc * dc  # contact over broken bonds (dc = 0: none)
        n_own = nbr.shape[0]
        pe = 0.0
        pe_c = 0.0
        e_broken = 0.0
        n_broken = 0
        n_slots = 0
        # backward bonds to rows < lo come first in the sum (smaller ids)
        for k in range(pull_rows.shape[0]):
            i = pull_rows[k]
            fi0 = f[i, 0]
            fi1 = f[i, 1]
            fi2 = f[i, 2] if d == 3 else 0.0
            xi0 = x[i, 0]
            xi1 = x[i, 1]
            xi2 = x[i, 2] if d == 3 else 0.0
            for t in range(ZH):
                s = backward[t]
                st = state[i, s]
                intact = st == INTACT
                if not (intact or (_broken(st) and dc2 > 0.0)):
                    continue
                j = nbr[i, s]
                if j >= lo or j < 0:
                    continue  # pushed below, later in the order (or no partner here)
                law = 0 if single else pair_law[mat[i], mat[j]]
                d0 = xi0 - x[j, 0]
                d1 = xi1 - x[j, 1]
                r2 = d0 * d0 + d1 * d1
                d2 = 0.0
                if d == 3:
                    d2 = xi2 - x[j, 2]
                    r2 += d2 * d2
                r = math.sqrt(r2)
                # (a bond that breaks here is counted by row j, its smaller-id end)
                rt = rt1 if single else laws[law, _RT]
                rc = rc1 if single else laws[law, _RC]
                if intact and (r > rt or r < rc):
                    state[i, s] = BROKEN_NOW
                    n_slots += 1
                    intact = False  # contact takes the pair over in this step
                if not intact:
                    if r2 < dc2 and r2 > 0.0:  # contact (its energy: row j's)
                        k = cfac * laws[law, _S0]
                        c = k * (dc - r) / r
                        fi0 += c * d0
                        fi1 += c * d1
                        fi2 += c * d2
                    continue
                if linear1:
                    c = -S01 * (r - r01) / r  # Eq. 15, Eq. 5: F along r_ij / r_ij
                else:
                    c = _force(law, r, laws) / r  # Eq. 5
                fi0 += c * d0
                fi1 += c * d1
                fi2 += c * d2
            f[i, 0] = fi0
            f[i, 1] = fi1
            if d == 3:
                f[i, 2] = fi2
        # the vector path: runs of one law the loops take (one material, partners
        # included: run_law, found at the rebuild), no energies (the scalar rows sum
        # pe in row order)
        vector = not want_energy
        # flat views for it, made once (a reshape per run costs a C call)
        D2i = D2.view(np.int64)
        xf = x.reshape(-1)
        sf = state.reshape(-1)
        ff = f.reshape(-1)
        vf = v.reshape(-1)
        rf = x_ref.reshape(-1)
        for b in range(starts.shape[0] - 1):
            a = starts[b]
            e = starts[b + 1]
            if vector and vec[b] and run_law[b] >= 0:
                m = e - a
                lw = run_law[b]  # its constants, as _force and the scalar rows read them
                S0b, r0b, rtb, rcb = laws[lw, _S0], laws[lw, _R0], laws[lw, _RT], laws[lw, _RC]
                ljb = laws[lw, _KIND] == 1.0
                softb, rpb = laws[lw, _KIND] == 2.0, laws[lw, _RP]
                Gb, Hb = laws[lw, _G], laws[lw, _H]
                ipb, iqb = int(laws[lw, _P]), int(laws[lw, _Q])
                kb = cfac * S0b  # its contact over broken bonds, as the scalar rows
                # (D and the kind compile-time constants: numba prunes the other loops)
                if D == 3 and ljb:
                    brk = _run_terms3_lj(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb,
                                         rcb, Gb, Hb, ipb, iqb, rpb, dc, kb, T)  # fmt: skip
                elif D == 3 and softb:
                    brk = _run_terms3_soft(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb,
                                           rcb, Gb, Hb, ipb, iqb, rpb, dc, kb, T)  # fmt: skip
                elif D == 3:
                    brk = _run_terms3(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb, rcb,
                                      Gb, Hb, ipb, iqb, rpb, dc, kb, T)  # fmt: skip
                elif ljb:
                    brk = _run_terms2_lj(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb,
                                         rcb, Gb, Hb, ipb, iqb, rpb, dc, kb, T)  # fmt: skip
                elif softb:
                    brk = _run_terms2_soft(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb,
                                           rcb, Gb, Hb, ipb, iqb, rpb, dc, kb, T)  # fmt: skip
                else:
                    brk = _run_terms2(xf, sf, a, m, fwd, offs, span, b, S0b, r0b, rtb, rcb,
                                      Gb, Hb, ipb, iqb, rpb, dc, kb, T)  # fmt: skip
                if brk:
                    # bonds of the run break now: broken, counted and their terms made contact
                    # terms as the scalar rows do (the rest of the run stays vectorised)
                    if D == 3:
                        n_broken, n_slots, e_broken = _run_breaks3(
                            x, state, a, m, fwd, offs, span, b, brk, T, rtb, rcb, dc, kb, lw, laws,
                            opposite, hi, hold, fuse, n_broken, n_slots, e_broken,
                        )  # fmt: skip
                    else:
                        n_broken, n_slots, e_broken = _run_breaks2(
                            x, state, a, m, fwd, offs, span, b, brk, T, rtb, rcb, dc, kb, lw, laws,
                            opposite, hi, hold, fuse, n_broken, n_slots, e_broken,
                        )  # fmt: skip
                if D == 3:
                    _run_sum3(ff, a, m, offs, order, b, T)
                else:
                    _run_sum2(ff, a, m, offs, order, b, T)
                if fuse:
                    # fused leapfrog (Eqs. 17-18) of the run, bitwise leapfrog(): written
                    # out here, since an inlined call increfs and decrefs every array it
                    # is passed, atomically, once per run
                    odd = 0  # rows held, with a boundary velocity or another material
                    m0 = mat[a]
                    for i in range(a, e):
                        odd += (hold[i] != 0) | (bc[i] >= 0) | (mat[i] != m0)
                    if odd and D == 3:  # (D a constant: numba prunes the other branch)
                        max_disp2, w_ext = _advance_rows3(
                            x, v, f, a, e, mat, mass_of_mat, dt, bc, bc_vel, x_ref, x_org,
                            hold, state, everyone, max_disp2, w_ext, exact,
                        )  # fmt: skip
                    elif odd:
                        max_disp2, w_ext = _advance_rows2(
                            x, v, f, a, e, mat, mass_of_mat, dt, bc, bc_vel, x_ref, x_org,
                            hold, state, everyone, max_disp2, w_ext, exact,
                        )  # fmt: skip
                    else:
                        # flat loops over the row-interleaved components (vectorised);
                        # X_ORG is x_org tiled RUN_MAX times, D2 scratch (one spare slot)
                        mass = mass_of_mat[m0]
                        base = d * a
                        if exact:
                            for q in range(d * m):
                                g = np.uint64(base + q)
                                # all loads before the stores: x, v and f lie at the same
                                # offsets modulo 4 kB, and a load after a store there waits
                                fq = ff[g]
                                vq = vf[g]
                                xq = xf[g]
                                rq = rf[g]
                                acc = fq / mass
                                vn = vq + dt * acc
                                xn = xq + dt * vn
                                dd = (xn - X_ORG[q]) - rq
                                ff[g] = 0.0  # used up: the next step accumulates into it
                                vf[g] = vn
                                xf[g] = xn
                                D2[q] = dd * dd
                        else:  # the same update; no x_ref read, velocities kept instead
                            for q in range(d * m):
                                g = np.uint64(base + q)
                                fq = ff[g]
                                vq = vf[g]
                                xq = xf[g]
                                acc = fq / mass
                                vn = vq + dt * acc
                                xn = xq + dt * vn
                                ff[g] = 0.0
                                vf[g] = vn
                                xf[g] = xn
                                D2[q] = vn * vn
                        # in bound mode first a vectorised look at the bit patterns
                        # (non-negative doubles order like int64): no entry above
                        # the running max and none negative as int64 (so no NaN,
                        # no -0.0), then no row can raise it, and the row-by-row
                        # pass below is skipped
                        look = not exact
                        if look:
                            D2[d * m] = max_disp2
                            top = D2i[d * m]
                            hi_b = np.int64(0)
                            lo_b = np.int64(0)
                            for q in range(d * m):
                                hi_b = max(hi_b, D2i[q])
                                lo_b = min(lo_b, D2i[q])
                            look = lo_b >= 0 and hi_b <= top
                        for k in range(0 if look else m):
                            q = d * k
                            if exact:  # = 0 + dd0^2 + dd1^2 (+ dd2^2), as row by row
                                disp2 = D2[q] + D2[q + 1]
                                if d == 3:
                                    disp2 += D2[q + 2]
                            else:
                                disp2 = max(max(0.0, D2[q]), D2[q + 1])  # as row by row
                                if d == 3:
                                    disp2 = max(disp2, D2[q + 2])
                            if disp2 > max_disp2 and _watched(state, a + k, everyone, Z):
                                max_disp2 = disp2
                continue
            for i in range(a, e):
                fi0 = f[i, 0]
                fi1 = f[i, 1]
                fi2 = f[i, 2] if d == 3 else 0.0
                mi = mat[i]
                # own position in registers (the compiler cannot prove f does not alias x)
                xi0 = x[i, 0]
                xi1 = x[i, 1]
                xi2 = x[i, 2] if d == 3 else 0.0
                broke = False
                for t in range(ZH):
                    s = fwd[t]
                    st = state[i, s]
                    intact = st == INTACT
                    if not (intact or (_broken(st) and dc2 > 0.0)):
                        continue
                    j = nbr[i, s]
                    if j < 0 or j >= n_own:
                        # a broken bond whose partner is beyond the halo, or a ghost
                        # (a bond across a period broken since the build: its contact
                        # is the lists', at the nearest image)
                        continue
                    law = 0 if single else pair_law[mi, mat[j]]
                    d0 = xi0 - x[j, 0]
                    d1 = xi1 - x[j, 1]
                    r2 = d0 * d0 + d1 * d1
                    d2 = 0.0
                    if d == 3:
                        d2 = xi2 - x[j, 2]
                        r2 += d2 * d2
                    r = math.sqrt(r2)
                    rt = rt1 if single else laws[law, _RT]
                    rc = rc1 if single else laws[law, _RC]
                    if intact and (r > rt or r < rc):
                        state[i, s] = BROKEN_NOW
                        n_slots += 1
                        n_broken += 1
                        e_broken += _fail_energy(law, r, laws)
                        broke = True
                        if span[b, t, 0] >= 0:
                            # the slot's intact rows are no longer a known range (a slot
                            # of broken rows only, <= -2, had no bond to break)
                            span[b, t, 0] = -1
                        if j < hi:
                            state[j, opposite[s]] = BROKEN_NOW
                            n_slots += 1
                            if fuse and hold[j] == 0:
                                hold[j] = 2  # keep x_k until the break is logged
                        intact = False  # contact takes the pair over in this step
                    if not intact:
                        if not (r2 < dc2 and r2 > 0.0):
                            continue
                        k = cfac * laws[law, _S0]  # contact (docs/deck.md, [contact])
                        c = k * (dc - r) / r
                        if want_energy:
                            pe_c += 0.5 * k * (dc - r) * (dc - r)
                    elif linear1:
                        c = -S01 * (r - r01) / r
                    else:
                        c = _force(law, r, laws) / r
                    t0 = c * d0
                    t1 = c * d1
                    t2 = c * d2
                    fi0 += t0
                    fi1 += t1
                    fi2 += t2
                    if j < hi:  # Newton's third law; rows >= hi pull their own
                        f[j, 0] -= t0
                        f[j, 1] -= t1
                        if d == 3:
                            f[j, 2] -= t2
                    if want_energy and intact:
                        pe += _phi(law, r, laws)
                f[i, 0] = fi0
                f[i, 1] = fi1
                if d == 3:
                    f[i, 2] = fi2
                if fuse and hold[i] == 0 and broke:
                    hold[i] = 2  # a bond broke: the log wants x_k; leapfrog() advances it
                elif fuse and hold[i] == 0:
                    # f_i is complete and no later row reads x_i: leapfrog (Eqs. 17-18)
                    # now, while the row is in cache; the same arithmetic as leapfrog()
                    mass = mass_of_mat[mi]
                    b_i = bc[i]
                    disp2 = 0.0
                    w = 0.0
                    for c in range(d):
                        fc = fi0 if c == 0 else (fi1 if c == 1 else fi2)
                        bcv = bc_vel[b_i, c] if b_i >= 0 else 0.0
                        xn, vn, wc = _advance(x[i, c], v[i, c], fc, mass, dt, b_i >= 0, bcv)
                        f[i, c] = 0.0  # used up: the next step accumulates into it
                        v[i, c] = vn
                        x[i, c] = xn
                        w += wc
                        if exact:
                            dd = (xn - x_org[c]) - x_ref[i, c]
                            disp2 += dd * dd
                        else:
                            disp2 = max(disp2, vn * vn)
                    w_ext += w
                    if disp2 > max_disp2 and _watched(state, i, everyone, Z):
                        max_disp2 = disp2
        return pe, n_broken, e_broken, n_slots, pe_c, max_disp2, w_ext

    return pull, push


_BOND_KERNELS = {D: _make_bond_kernels(D) for D in (2, 3)}


#: placeholder leapfrog arguments of an unfused push (typed like the real ones,
#: so both calls use one compiled kernel), built once per dimension
_NOT_FUSED = {
    d: (
        np.zeros(1),
        1.0,
        np.zeros(0, np.int16),
        np.zeros((0, d)),
        np.zeros((0, d), np.float32),
        np.zeros(d),
        np.zeros(0, np.uint8),
        False,
        False,
    )  # fmt: skip
    for d in (2, 3)
}


def _check_slots(x, nbr):
    if nbr.shape[1] != (6 if x.shape[1] == 2 else 12):
        raise ValueError(f"{x.shape[1]}D bond kernels need 6 or 12 slots, got {nbr.shape[1]}")


def bond_forces_pull(
    x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, order, forward, contact=None
):  # fmt: skip
    """Bond forces on owned rows ``lo..hi-1``, every bond computed at this end.

    And the contact of the pairs whose bond broke (``contact``), in the broken
    bond's place in the sum.

    Parameters
    ----------
    x : (n, d) float64
        Positions of owned and ghost rows [m].
    mat : (n,) int32
        Material index.
    lo, hi : int
        Rows to compute.
    nbr : (n_owned, z) int32
        Local row of the partner in each slot (-1: none).
    state : (n_owned, z) int8
        Bond states, updated in place (INTACT -> BROKEN_NOW).
    pair_law : (n_mat, n_mat) int32
        Law index of a bond between two materials.
    laws : (n_laws, len(COLUMNS)) float64
        Law table (pmpar.materials.base.COLUMNS).
    f : (n_owned, d) float64
        Forces [N], rows ``lo..hi-1`` overwritten.
    want_energy : bool
        Accumulate the potential energy (only on thermo steps).
    order : (z,) int64
        Slots in summation order (backward by partner id, then forward).
    forward : (z,) bool
        Slot's partner has the larger id: the bond is counted at this end.
    contact : tuple or None
        ``(d_c, factor)``: the contact distance [m] and stiffness factor
        (``k = factor * S0`` of the pair's law) of the pairs whose bond broke
        (slots BROKEN or BROKEN_NOW with a partner here, a bond that breaks in
        this call included): ``F = k (d_c - r)`` where ``r < d_c``, summed in
        the slot's place. None: no contact over broken bonds. (Pairs across a
        periodic boundary are the contact lists': their separation here is not
        the nearest image, and a plain one is longer than ``d_c``.)

    Returns
    -------
    pe : float
        Potential energy of intact bonds counted at their smaller-id end [J].
    n_broken : int
        Bonds that broke now, counted at their smaller-id end.
    e_broken : float
        Energy those bonds took out of the system (the jump to contact, :func:`_fail_energy`) [J].
    n_slots : int
        Slots of these rows that broke now.
    pe_contact : float
        Contact energy ``k (d_c - r)^2 / 2`` of the broken bonds' pairs, counted at their
        smaller-id end [J].
    """
    _check_slots(x, nbr)
    dc, cfac = (0.0, 0.0) if contact is None else contact
    return _BOND_KERNELS[x.shape[1]][0](
        x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, order, forward,
        float(dc), float(cfac),
    )  # fmt: skip


def bond_forces_push(
    x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, pull_rows, backward, fwd, opposite,
    runs=None, fused=None, contact=None,
):  # fmt: skip
    """Bond forces on owned rows ``lo..hi-1``, each bond among them computed once.

    Needs only the positions of owned rows: the caller guarantees that no row
    in ``lo..hi-1`` has an intact bond to a ghost (:func:`bond_plan`). Bonds to
    rows ``>= hi`` are computed here for this end only (those rows pull);
    bonds from rows ``< lo`` are pulled first by the rows in ``pull_rows``.

    Parameters
    ----------
    pull_rows : (m,) int64
        Rows in ``lo..hi-1`` with an intact bond to a row ``< lo``, increasing.
    backward : (z_b,) int64
        Backward slots in increasing partner id.
    fwd : (z_f,) int64
        Forward slots in slot order.
    opposite : (z,) int64
        Slot in which the partner sees the same bond.
    runs : tuple or None
        :func:`bond_runs` of these rows (built here if None, without
        ``n_own``: rows bonded to rows ``>= hi`` then take the scalar rows; a
        Simulation passes its own, which vectorise them too). With one linear
        law and no energy wanted, the regular runs are computed by vectorised
        loops, bitwise what the scalar rows give. Valid between rebuilds: the
        kernel updates their ``span`` when a bond breaks (in place); any other
        change of the bond states needs new runs.
    fused : tuple or None
        ``(v, mass_of_mat, dt, bc, bc_vel, x_ref, x_org, hold, everyone, exact)``: also
        advance every row with ``hold[i] == 0`` by leapfrog (as :func:`leapfrog`,
        bitwise) as soon as its force is complete; the caller advances the
        others (:func:`leapfrog` with the same ``lo, hi, hold``). Rows whose
        position another row still needs this step (bonds leaving
        ``lo..hi-1``, contact partners) must be held. Rows with a bond that
        breaks now are not advanced either (marked ``hold = 2``, which the
        caller resets after :func:`leapfrog`), so that the broken-bond log sees
        every endpoint at ``x_k``. Only for steps after the first that need no
        whole-step velocities or energies.
    contact : tuple or None
        ``(d_c, factor)``, as :func:`bond_forces_pull` (the vectorised runs
        compute it too, bitwise).

    Returns
    -------
    pe, n_broken, e_broken, n_slots, pe_contact
        As :func:`bond_forces_pull`; with ``fused`` also ``max_disp2`` and
        ``w_ext`` of the advanced rows (see :func:`leapfrog`).
    """
    _check_slots(x, nbr)
    d = x.shape[1]
    if runs is None:
        runs = bond_runs(nbr, state, fwd, lo, hi, mat, pair_law, laws)
    if runs[0][0] != lo or runs[0][-1] != hi:  # the kernel trusts them: no bounds checks
        raise ValueError(f"runs cover rows {runs[0][0]}..{runs[0][-1]}, not {lo}..{hi}")
    fuse = fused is not None
    if not fuse:
        fused = (x,) + _NOT_FUSED[d]
    else:
        _SCRATCH[d][0].reshape(RUN_MAX, d)[:] = fused[6]  # x_org per interleaved component
    dc, cfac = (0.0, 0.0) if contact is None else contact
    out = _BOND_KERNELS[d][1](
        x, mat, lo, hi, nbr, state, pair_law, laws, f, want_energy, pull_rows, backward, fwd,
        opposite, *runs, _TERMS[d], *_SCRATCH[d], fuse, *fused, float(dc), float(cfac),
    )  # fmt: skip
    return out if fuse else out[:5]


@njit(cache=True)
def wrap_rows(state, n_owned):
    """Owned rows with a bond across a periodic boundary (a WRAP slot), increasing."""
    m = 0
    for i in range(n_owned):
        for s in range(state.shape[1]):
            if state[i, s] == WRAP:
                m += 1
                break
    out = np.empty(m, dtype=np.int64)
    m = 0
    for i in range(n_owned):
        for s in range(state.shape[1]):
            if state[i, s] == WRAP:
                out[m] = i
                m += 1
                break
    return out


@njit(cache=True, error_model="numpy")
def wrap_bond_forces(x, gid, mat, rows, nbr, state, pair_law, laws, f, want_energy, order, per):
    """Bonds across a periodic boundary (WRAP slots) of ``rows``, added to ``f`` last.

    Each endpoint computes its own term, after every other bond of its row
    (the fused push holds these rows: :func:`hold_rows`), in the slot order
    ``order``, from the nearest-image separation: ``d = x_i - x_j``, then
    ``d_c -= L_c rint(d_c / L_c)`` along periodic axes (``per[c] = L_c > 0``
    [m]). The partner computes ``-d`` exactly (IEEE negation commutes with
    both roundings), so both ends get the same length, the same force with
    the opposite sign and the same breaking decision, on whichever rank each
    lives. Rank-count independent: the order depends on the slots only.
    Bonds are counted (energy, breaks) at the endpoint with the smaller
    global id.

    Returns
    -------
    pe, n_broken, e_broken, n_slots
        As :func:`bond_forces_pull` (no contact: a bond across a period that
        breaks is the contact lists' pair, at the nearest image).
    """
    d = x.shape[1]
    z = state.shape[1]
    pe = 0.0
    e_broken = 0.0
    n_broken = 0
    n_slots = 0
    dd = np.empty(3)
    for k in range(rows.shape[0]):
        i = rows[k]
        for t in range(z):
            s = order[t]
            if state[i, s] != WRAP:
                continue
            j = nbr[i, s]
            law = pair_law[mat[i], mat[j]]
            r = math.sqrt(_sep_into(x, i, j, per, dd))
            mine = gid[i] < gid[j]
            if r > laws[law, _RT] or r < laws[law, _RC]:
                state[i, s] = BROKEN_NOW
                n_slots += 1
                if mine:
                    n_broken += 1
                    e_broken += _fail_energy(law, r, laws)
                continue
            if laws[law, _KIND] == 0.0:
                c0 = -laws[law, _S0] * (r - laws[law, _R0]) / r  # Eq. 15, Eq. 5
            else:
                c0 = _force(law, r, laws) / r  # Eq. 1, Eq. 5
            for c in range(d):
                f[i, c] += c0 * dd[c]
            if want_energy and mine:
                pe += _phi(law, r, laws)
    return pe, n_broken, e_broken, n_slots
