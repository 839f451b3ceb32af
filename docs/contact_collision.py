"""Leapfrog's energy error on one head-on collision through a linear contact.

The table in docs/output.md ("What the ledger does not close exactly"): two
particles meet through the contact ``F = k (d_c - r)`` (zero beyond ``d_c``),
in the relative coordinate with the pair's reduced mass, integrated with
leapfrog (Eqs. 17-18) from entry phases spread uniformly over one step. The
mean and rms of the relative energy change per collision, against
``omega_c dt`` (``omega_c = sqrt(k / m_eff)``). Run: ``python docs/contact_collision.py``.
"""

from __future__ import annotations

import math

import numpy as np


def collision_gain(omega_dt: float, n: int = 400_000, seed: int = 1) -> tuple[float, float, float]:
    """Mean, its standard error, and rms of ``E_after / E_before - 1`` over ``n`` phases."""
    rng = np.random.default_rng(seed)
    h = omega_dt  # k = m_eff = d_c = 1: omega_c = 1
    v0 = 1e-3
    r = 1.0 + v0 * h * rng.random(n)  # one step's travel outside the contact
    v = np.full(n, -v0)  # v_{-1/2}, approaching
    for _ in range(int(10 * math.pi / omega_dt) + 10):  # in, back out, and away
        v += h * np.where(r < 1.0, 1.0 - r, 0.0)
        r += h * v
    e = v * v / (v0 * v0) - 1.0
    return float(e.mean()), float(e.std() / math.sqrt(n)), float(e.std())


if __name__ == "__main__":
    print("| omega_c dt | mean gain per collision | standard error | rms |")
    print("|---:|---:|---:|---:|")
    for w in (0.8, 0.56, 0.4, 0.28, 0.2):
        mean, err, rms = collision_gain(w)
        print(f"| {w:.2f} | {mean:.2g} | {err:.1g} | {rms:.2g} |")
