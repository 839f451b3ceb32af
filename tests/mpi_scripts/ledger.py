"""Run energy-ledger cases (tests/ledger_cases.py) on all ranks of COMM_WORLD.

usage: ledger.py OUT.json SAFETY CASE [CASE ...]

Rank 0 writes, per case, the relative balance of every thermo row, the
momentum at the first and last step and the mechanism counters.
"""

import json
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import ledger_cases  # noqa: E402

from pmpar.sim import excepthook_abort  # noqa: E402

comm = MPI.COMM_WORLD
excepthook_abort(comm)
out, safety, names = sys.argv[1], float(sys.argv[2]), sys.argv[3:]
res = {}
for name in names:
    r = ledger_cases.run(name, safety, comm)
    res[name] = {
        "balance_rel": r["balance_rel"].tolist(),
        "p0": np.asarray(r["p0"]).tolist(),
        "p1": np.asarray(r["p1"]).tolist(),
        "momentum_scale": float(r["momentum_scale"]),
        "broken": int(r["broken"]),
        "migrated": r["migrated"],
        "rebalances": r["rebalances"],
    }
if comm.Get_rank() == 0:
    Path(out).write_text(json.dumps(res))
