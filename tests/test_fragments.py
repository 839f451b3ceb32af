"""Fragments: connected components over intact bonds, the same on any number of ranks."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from helpers import make_sim
from mpi4py import MPI

from pmpar.comm import fragments


def components(nbr_gid: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Independent check: breadth-first search, label = smallest id in the component."""
    n = len(nbr_gid)
    lab = np.full(n, -1, dtype=np.int64)
    for s in range(n):
        if lab[s] >= 0:
            continue
        comp, q = [s], deque([s])
        lab[s] = s
        while q:
            i = q.popleft()
            for j, st in zip(nbr_gid[i], state[i], strict=True):
                if st == 1 and lab[j] < 0:
                    lab[j] = s
                    comp.append(j)
                    q.append(j)
        lab[comp] = min(comp)
    return lab


TWO = """
[lattice]
kind = "triangular"
spacing = 0.01
size = [0.3, 0.1]
[[material]]
name = "m"
density = 1000.0
law = "linear"
E = 1.0e9
r_t = 1.01
[[region]]
material = "m"
shape = "all"
[[region]]
material = "void"
shape = "box"
min = [0.1, 0.0]
max = [0.125, 0.1]
[run]
steps = 1
"""


def test_two_separate_pieces_are_two_fragments():
    sim = make_sim(TWO)
    sim.step()
    lab = fragments.labels(sim)
    st = sim.store
    left = st.x0[:, 0] < 0.1
    assert len(np.unique(lab)) == 2
    assert np.all(lab[left] == st.gid[left].min()) and np.all(lab[~left] == st.gid[~left].min())
    stats = fragments.statistics(sim, lab)
    m = sim.mass_of_mat[0]
    assert stats["fragments"] == 2
    assert stats["largest_fragment_mass"] == pytest.approx(m * max(left.sum(), (~left).sum()))
    assert stats["fragment_masses"].sum() == 2


def test_labels_match_a_breadth_first_search_after_fragmentation():
    from conftest import ROOT

    text = (ROOT / "jobs" / "punch.toml").read_text().replace("t_end = 4.0e-4", "steps = 150")
    sim = make_sim(text, ["lattice.spacing=0.005", "initial.region.0.velocity=[0.0, -400.0]"])
    sim.run()
    lab = fragments.labels(sim)
    g = sim.gather()
    want = components(g["nbr_gid"], g["state"])
    assert np.array_equal(lab[np.argsort(sim.store.gid[: sim.store.n_owned])], want)
    assert len(np.unique(want)) > 10  # it did fragment
    n_frag = fragments.count_distinct(MPI.COMM_SELF, lab)
    assert n_frag == len(np.unique(want))
