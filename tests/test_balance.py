"""Dynamic load balance: slab cuts re-placed when particles pile up in one slab,
with results bitwise the same as without re-balancing and as on one rank."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCRIPTS, run_mpi

DRIFT = """
[lattice]
kind = "triangular"
spacing = 0.005
size = [0.1, 0.2]
[[material]]
name = "m"
density = 2000.0
law = "linear"
E = 3.0e10
r_t = 1.01
[initial]
velocity = [0.0, 400.0]      # the whole body flies along the slab axis
random_velocity = 5.0
[run]
steps = 900
thermo_every = 100
[output]
every = 300
"""


def _dump(tmp_path, n, limit):
    deck = tmp_path / "drift.toml"
    deck.write_text(DRIFT)
    out = tmp_path / f"dump{n}_{limit}.npz"
    args = [str(SCRIPTS / "run_and_dump.py"), str(deck), str(out)]
    r = run_mpi(n, args + ["--set", f"decomposition.rebalance={limit}"])
    assert r.returncode == 0, r.stderr[-3000:]
    return dict(np.load(out))


@pytest.mark.mpi
def test_rebalanced_cuts_follow_the_body_and_the_run_is_bitwise_the_same(tmp_path):
    one, fixed, moving = (_dump(tmp_path, n, lim) for n, lim in ((1, 0.0), (3, 0.0), (3, 1.25)))
    n = len(one["x"])
    # without re-balancing the cuts stay where they were and the body leaves them
    # behind: at the end the last slab holds far more than its share
    assert int(fixed["rebalances"]) == 0
    assert np.array_equal(fixed["cuts_end"], fixed["cuts"])
    assert fixed["owned_end"].sum() == n and fixed["owned_end"].max() > 1.5 * n / 3
    # with it, the cuts were re-placed and moved along +y with the body (400 m/s for
    # 900 steps), and the ranks stay near their share
    assert int(moving["rebalances"]) > 0
    assert np.array_equal(moving["cuts"], fixed["cuts"])  # the same start
    shift = moving["cuts_end"][1:-1] - moving["cuts"][1:-1]
    travel = np.mean(one["x"][:, 1] - one["x0"][:, 1])
    assert travel > 0.05  # a quarter of the body's height
    assert np.all(shift > 0.5 * travel) and np.all(shift < 1.5 * travel), (shift, travel)
    assert moving["owned_end"].sum() == n and moving["owned_end"].max() < 1.3 * n / 3
    # where particles live changes, never what they do: the same state, by global id
    for other in (fixed, moving):
        for k in ("x", "v", "state"):
            assert np.array_equal(one[k], other[k]), k


@pytest.mark.mpi
def test_rebalance_is_logged(tmp_path):
    deck = tmp_path / "drift.toml"
    deck.write_text(DRIFT)
    r = run_mpi(3, ["-m", "pmpar", "run", str(deck), "-o", str(tmp_path / "o")])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "rebalance at step" in r.stdout
    table = r.stdout.split("section")[1]
    assert "force" in table
