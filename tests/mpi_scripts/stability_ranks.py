"""Print pmpar.stability.estimate of a multi-material body with contacts (for the rank test).

usage: stability_ranks.py {tri,fcc}: a triangular body periodic along y, or an
FCC one periodic along z; bonds broken across x = 0.1 m, compressed along x.
"""

import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from helpers import make_sim  # noqa: E402
from test_stability import _deck  # noqa: E402

from pmpar import kernels, stability  # noqa: E402

comm = MPI.COMM_WORLD
if sys.argv[1] == "tri":
    text = _deck("triangular", (0.3, 7 * 0.01 * 3**0.5), '["y"]')
else:
    text = _deck("fcc", (0.3, 0.04, 12 * 0.01 * (2.0 / 3.0) ** 0.5), '["z"]')
sim = make_sim(text, comm=comm)
sim.rebuild()
st = sim.store
n = st.n_owned
# break the bonds across x = 0.1 (both ends decide from the same positions)
y = st.x[:, 0]
for i in range(n):
    for s in range(st.state.shape[1]):
        if st.state[i, s] == kernels.INTACT:
            j = st.nbr[i, s]
            if (y[i] - 0.1) * (y[j] - 0.1) < 0:
                st.state[i, s] = kernels.BROKEN
# compress along x, jitter keyed by global id
x = st.x[:n]
x[:, 0] = 0.15 + 0.96 * (x[:, 0] - 0.15)
for c in range(x.shape[1]):
    x[:, c] += 0.02 * 0.01 * (2 * kernels.uniform(5, 99, st.gid[:n], c) - 1)
sim._need_rebuild = True
est = stability.estimate(sim)
a = np.array(est.lam)
comm.Bcast(a)
assert a == est.lam
if comm.Get_rank() == 0:
    print(f"lam {est.lam!r} {est.ritz!r} {est.residual!r} {est.local!r} {est.products}")
