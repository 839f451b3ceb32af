"""Memory bandwidth, and the bytes and flops one pmpar particle-step must move.

usage: python scaling/stream.py [--n 5e7] [--repeat 10] [--rate R] [--kind fcc]
       [--json scaling/results/stream.json]
       mpirun -n 2 python scaling/stream.py ...      (every rank its own arrays)

1. **STREAM-like kernels** in numba-jitted loops on float64 arrays of ``--n``
   elements each (one thread per rank, every rank its own arrays, all ranks at
   once between barriers; best of ``--repeat``):

   * copy ``a[i] = b[i]``: 16 B per element (STREAM), 24 B with write-allocate,
   * triad ``a[i] = b[i] + s c[i]``: 24 B (STREAM), 32 B with write-allocate.

   STREAM counts the bytes the program asks for. A store to a line not in the
   cache first reads the line (write-allocate, "RFO") unless the store is
   non-temporal; numba emits ordinary stores, so the bus may carry up to the
   write-allocate count (recent Intel servers sometimes skip the read of a
   fully written line). Both counts are reported. *Total*: all ranks' bytes
   over the slowest rank's time, in the repeat where that is shortest; *per
   rank*: every rank's rate in that same repeat, with the *spread* (slowest /
   fastest rank; near 1 if they really ran at the same time: another job on
   the cores breaks this) and every rank's best repeat on its own.

   STREAM asks for arrays of at least 4x the last-level cache. This VM reports
   a 480 MiB L3 (the host's; a share of it is ours): the default 5e7 elements
   (400 MB per array, 1.2 GB per rank) is what fits the time budget; check
   with a larger ``--n`` that the rate does not fall further.

2. **Divider throughput**: ``sqrt`` followed by a divide, as in a bond,
   ``c = -S0 (r - r0) / r`` with ``r = sqrt(r2)``, on an array that stays in L1,
   in two forms: *scalar* (four independent accumulators: no vectorisation
   without fast-math, which is how pmpar's scalar rows compile: ``vsqrtsd`` and
   ``vdivsd``) and *vector* (an array map the compiler vectorises, as it does
   pmpar's runs of rows, ``pmpar.kernels.bond_runs``). Also a divide alone
   (leapfrog's ``f / m``), scalar and vector. Reported in ns per element.

3. **The model of a particle-step** (one linear law, the vectorised push over
   runs of rows with the fused leapfrog, no bond breaking; read from
   ``pmpar.kernels.bond_forces_push`` as called by
   ``pmpar.sim.Simulation.compute_forces`` on a plain step): the bytes of every
   array a particle-step touches, the bandwidth-bound ceiling in
   particle-steps/s (measured bandwidth / bytes), the flops, square roots and
   divides, and the divider-bound compute ceiling. ``--rate`` compares a measured
   step rate with both.

Memory note (Firecracker VM): fresh pages are slow to touch the first time
(see scaling/README.md); the arrays are filled and every kernel is run once
before timing.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

# --------------------------------------------------------------------------
# kernels
# --------------------------------------------------------------------------


@njit
def _fill(a, value):
    for i in range(a.size):
        a[i] = value + 1e-9 * (i % 1000)


@njit
def _copy(a, b):
    for i in range(a.size):
        a[i] = b[i]


@njit
def _triad(a, b, c, s):
    for i in range(a.size):
        a[i] = b[i] + s * c[i]


@njit(error_model="numpy")
def _sqrt_div_scalar(r2, s0, r0, reps):
    """Bond-like ``-s0 (sqrt(r2) - r0) / sqrt(r2)``, summed in 4 independent chains."""
    acc0 = 0.0
    acc1 = 0.0
    acc2 = 0.0
    acc3 = 0.0
    n = r2.size - r2.size % 4
    for _ in range(reps):
        for i in range(0, n, 4):
            r = np.sqrt(r2[i])
            acc0 += -s0 * (r - r0) / r
            r = np.sqrt(r2[i + 1])
            acc1 += -s0 * (r - r0) / r
            r = np.sqrt(r2[i + 2])
            acc2 += -s0 * (r - r0) / r
            r = np.sqrt(r2[i + 3])
            acc3 += -s0 * (r - r0) / r
    return acc0 + acc1 + acc2 + acc3


@njit(error_model="numpy")
def _sqrt_div_vector(r2, out, s0, r0, reps):
    """The same expression as an array map (vectorised by LLVM)."""
    for _ in range(reps):
        for i in range(r2.size):
            r = np.sqrt(r2[i])
            out[i] = -s0 * (r - r0) / r
        r0 = r0 + out[0] * 1e-300  # keep the repeats from being merged


@njit(error_model="numpy")
def _div_vector(f, out, m, reps):
    """``f / m`` as an array map (vectorised: the fused leapfrog's acceleration)."""
    for _ in range(reps):
        for i in range(f.size):
            out[i] = f[i] / m
        m = m + out[0] * 1e-300


@njit(error_model="numpy")
def _div_scalar(f, m, reps):
    """``f / m`` summed in 4 independent chains (leapfrog's acceleration)."""
    acc0 = 0.0
    acc1 = 0.0
    acc2 = 0.0
    acc3 = 0.0
    n = f.size - f.size % 4
    for _ in range(reps):
        for i in range(0, n, 4):
            acc0 += f[i] / m
            acc1 += f[i + 1] / m
            acc2 += f[i + 2] / m
            acc3 += f[i + 3] / m
        m = m + acc0 * 1e-300
    return acc0 + acc1 + acc2 + acc3


def _asm_counts(fn, names) -> dict:
    """How often each instruction in ``names`` occurs in the compiled ``fn``."""
    import re

    try:
        asm = "\n".join(fn.inspect_asm().values())
    except Exception:  # noqa: BLE001 - diagnostics only
        return {}
    return {n: len(re.findall(r"\b" + n + r"\b", asm)) for n in names}


# --------------------------------------------------------------------------
# measurements
# --------------------------------------------------------------------------


def measure_stream(comm, n: int, repeat: int) -> dict:
    """Best-of-``repeat`` copy and triad rates on this rank and on all ranks together.

    Parameters
    ----------
    comm : mpi4py.MPI.Comm
        All ranks run the kernels at the same time, each on its own arrays.
    n : int
        Elements per array (float64).
    repeat : int
        Timed repetitions of each kernel.

    Returns
    -------
    dict
        For ``copy`` and ``triad``: ``best_s_rank`` (this rank's best time [s]),
        ``rank_GBs`` / ``rank_GBs_wa`` (this rank's best rate [1e9 B/s], STREAM
        bytes and with write-allocate), ``total_GBs`` / ``total_GBs_wa`` (all
        ranks' bytes over the slowest rank's time in the repeat where that is
        shortest [1e9 B/s]), ``per_rank_GBs`` (every rank's rate in that repeat),
        ``spread`` (slowest / fastest rank's time in it: near 1 if the ranks
        really ran at the same time) and ``per_rank_best_GBs`` (every rank's
        best rate, from any repeat).
    """
    a = np.empty(n)
    b = np.empty(n)
    c = np.empty(n)
    _fill(a, 1.0)
    _fill(b, 2.0)
    _fill(c, 0.5)
    _copy(a, b)
    _triad(a, b, c, 3.0)  # compiled and every page touched
    out = {}
    rank, size = comm.Get_rank(), comm.Get_size()
    for name, bytes_stream, bytes_wa, run in (
        ("copy", 16, 24, lambda: _copy(a, b)),
        ("triad", 24, 32, lambda: _triad(a, b, c, 3.0)),
    ):
        times = []
        for _ in range(repeat):
            comm.Barrier()
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
        times = np.array(comm.allgather(times))  # (rank, repeat) [s]
        slowest = times.max(axis=0)
        k = int(np.argmin(slowest))  # the best repeat of all ranks together
        best_rank = float(times[rank].min())
        out[name] = {
            "bytes_per_element": bytes_stream,
            "bytes_per_element_wa": bytes_wa,
            "best_s_rank": best_rank,
            "rank_GBs": bytes_stream * n / best_rank / 1e9,
            "rank_GBs_wa": bytes_wa * n / best_rank / 1e9,
            "per_rank_best_GBs": [float(bytes_stream * n / t / 1e9) for t in times.min(axis=1)],
            "per_rank_GBs": [float(bytes_stream * n / t / 1e9) for t in times[:, k]],
            "spread": float(times[:, k].max() / times[:, k].min()),
            "total_GBs": size * bytes_stream * n / float(slowest[k]) / 1e9,
            "total_GBs_wa": size * bytes_wa * n / float(slowest[k]) / 1e9,
        }
    return out


def measure_divider(comm, n: int = 2048, seconds: float = 0.02, tries: int = 30) -> dict:
    """ns per element of scalar sqrt+div, vectorised sqrt+div and scalar div (L1-resident data).

    Parameters
    ----------
    comm : mpi4py.MPI.Comm
        All ranks measure at once (each its own core); every number is the
        best of ``tries`` calls, averaged over the ranks.
    n : int
        Array length (16 kB at the default: stays in L1).
    seconds : float
        Approximate time of one timed call [s] (short calls: the best of many
        is the one no other process interrupted).
    tries : int
        Timed calls per kernel.

    Returns
    -------
    dict
        ``sqrt_div_scalar_ns``, ``sqrt_div_vector_ns``, ``div_scalar_ns``,
        ``div_vector_ns`` [ns per element] and the instruction counts found in
        the compiled code.
    """
    rng = np.random.default_rng(1)
    r2 = 1.0 + 0.01 * rng.random(n)
    out = np.empty(n)
    kernels = {
        "sqrt_div_scalar_ns": lambda reps: _sqrt_div_scalar(r2, 1.0, 1.0, reps),
        "sqrt_div_vector_ns": lambda reps: _sqrt_div_vector(r2, out, 1.0, 1.0, reps),
        "div_scalar_ns": lambda reps: _div_scalar(r2, 1.5, reps),
        "div_vector_ns": lambda reps: _div_vector(r2, out, 1.5, reps),
    }
    res = {}
    for key, run in kernels.items():
        run(1)
        t0 = time.perf_counter()
        run(50)
        per = (time.perf_counter() - t0) / (50 * n)
        reps = max(1, int(seconds / (per * n)))
        comm.Barrier()
        best = np.inf
        for _ in range(tries):
            t0 = time.perf_counter()
            run(reps)
            best = min(best, time.perf_counter() - t0)
        res[key] = comm.allreduce(best / (reps * n) * 1e9) / comm.Get_size()
    res["asm"] = {
        "sqrt_div_scalar": _asm_counts(_sqrt_div_scalar, ("vsqrtsd", "vsqrtpd", "vdivsd")),
        "sqrt_div_vector": _asm_counts(_sqrt_div_vector, ("vsqrtsd", "vsqrtpd", "vdivpd")),
    }
    return res


# --------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------

#: lattice -> (dimension d, coordination z)
LATTICES = {"fcc": (3, 12), "triangular": (2, 6)}


def step_bytes(kind: str) -> list[dict]:
    """Bytes per particle-step, array by array (pmpar, one material, push rows, no breaking).

    Parameters
    ----------
    kind : {"fcc", "triangular"}
        Lattice (3D, z = 12, or 2D, z = 6).

    Returns
    -------
    list of dict
        One row per array access: ``kernel``, ``array``, ``dtype``, ``access``,
        ``min`` (bytes the arrays must move, each array streamed once per
        kernel, STREAM counting: no write-allocate) [B], ``wa`` (extra line
        reads of write-allocate for stores to arrays not read first) [B],
        ``coded`` (bytes as the kernels are written, write-allocate included) [B]
        and ``note``.
    """
    d, z = LATTICES[kind]
    pos = 8 * d  # one float64 row (x, v, f)
    rows = [
        # bond_forces_push over runs of rows (pmpar.kernels.bond_runs), vectorised:
        # per forward slot read x[i] and x[i + off] (partner rows are a line, a
        # layer or a plane ahead: cached once read); the states only in runs with
        # broken bonds (the intact rows of a pristine line are known: span); the
        # terms go to a 12-36 kB buffer in L1; f[i + off] -= terms, then f[i] += own
        ("force", "x", "float64", "r", pos, 0, pos, "x_i; partner rows cached (once)"),
        ("force", "nbr", "int32", "r", 0, 0, 0, "not read by vectorised runs (scalar rows only)"),
        ("force", "state", "int8", "r", 0, 0, 0, f"only runs with broken bonds ({z} B then)"),
        ("force", "mat, bc, hold", "mixed", "r", 7, 0, 7, "run check before the fused update"),
        (
            "force",
            "f",
            "float64",
            "rmw",
            0,
            0,
            2 * pos,
            "first touched by a partner scatter "
            "(line read), zeroed after use, written back; no zeroing pass",
        ),  # fmt: skip
        # fused leapfrog of the run right after its forces (rows in L1): f[i]
        # cached; v read and written; x written (read above); x_ref (float32) read
        ("leapfrog", "v", "float64", "rmw", 2 * pos, 0, 2 * pos, "read and written"),
        ("leapfrog", "x", "float64", "w", pos, 0, pos, "written (read in force)"),
        (
            "leapfrog",
            "x_ref",
            "float32",
            "r",
            0,
            0,
            0,
            "read only once the drift bound passes skin/2 (Simulation._rebuild_check)",
        ),  # fmt: skip
        ("leapfrog", "state", "int8", "r", 0, 0, 0, "only if disp2 beats the running max"),
    ]
    keys = ("kernel", "array", "dtype", "access", "min", "wa", "coded", "note")
    return [dict(zip(keys, r, strict=True)) for r in rows]


def step_flops(kind: str) -> dict:
    """Floating-point work per particle-step (push: z/2 bonds computed per particle).

    Per bond (linear law, ``c = -S0 (r - r0) / r``): ``d`` subtractions, ``d``
    multiplications and ``d - 1`` additions for ``r^2``, one sqrt, one
    subtraction, one multiplication, one divide, ``d`` multiplications by
    ``c``, ``d`` additions into ``f_i`` and ``d`` subtractions from ``f_j``:
    ``6 d + 1`` flops + sqrt + div. Leapfrog per component: ``f / m`` (a divide:
    not hoisted without fast-math), 10 flops for ``v_k``, ``v_{k+1/2}``,
    ``x``, ``|v|^2`` and the displacement, plus 3 per particle for the kinetic
    energy.

    Returns
    -------
    dict
        ``bonds`` (bonds computed per particle), ``flops`` (excluding sqrt and
        div), ``sqrt``, ``div``, each per particle-step.
    """
    d, z = LATTICES[kind]
    bonds = z // 2
    per_bond = 6 * d + 1
    leap = 10 * d + 3
    return {
        "bonds": bonds,
        "flops_bond": per_bond * bonds,
        "flops_leapfrog": leap,
        "flops": per_bond * bonds + leap,
        "sqrt": bonds,
        "div": bonds + d,
    }


def totals(rows: list[dict]) -> dict:
    """Sums over :func:`step_bytes` rows [B]: ``min``, ``min_wa``, ``coded`` and per kernel."""
    return {
        "min": sum(r["min"] for r in rows),
        "min_wa": sum(r["min"] + r["wa"] for r in rows),
        "coded": sum(r["coded"] for r in rows),
        "force_min": sum(r["min"] for r in rows if r["kernel"] == "force"),
        "leapfrog_min": sum(r["min"] for r in rows if r["kernel"] == "leapfrog"),
    }


def _print_bytes(kind: str, rows: list[dict]) -> None:
    d, z = LATTICES[kind]
    print(f"\nbytes per particle-step, {kind} (d = {d}, z = {z}, float64 positions, one material)")
    print(
        f"{'kernel':<9} {'array':<16} {'dtype':<8} {'acc':<4} {'min':>5} {'+WA':>5} "
        f"{'coded':>6}  note"
    )
    for r in rows:
        print(
            f"{r['kernel']:<9} {r['array']:<16} {r['dtype']:<8} {r['access']:<4} "
            f"{r['min']:>5} {r['wa']:>5} {r['coded']:>6}  {r['note']}"
        )
    tot = totals(rows)
    print(
        f"{'total':<9} {'':<16} {'':<8} {'':<4} {tot['min']:>5} "
        f"{tot['min_wa'] - tot['min']:>5} {tot['coded']:>6}  "
        f"min = force {tot['force_min']} + leapfrog {tot['leapfrog_min']}; "
        f"min+WA = {tot['min_wa']}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=5e7, help="elements per array (float64)")
    ap.add_argument("--repeat", type=int, default=10, help="timed repeats; the best is kept")
    ap.add_argument(
        "--bw",
        type=float,
        default=None,
        help="skip the measurement: triad bandwidth [GB/s, STREAM bytes] per rank",
    )
    ap.add_argument(
        "--rate",
        type=float,
        default=None,
        help="measured pmpar particle-steps/s on these ranks, compared with the ceilings",
    )
    ap.add_argument("--kind", default="fcc", choices=tuple(LATTICES), help="lattice of --rate")
    ap.add_argument("--json", default=None, help="append the record (JSON line) to this file")
    a = ap.parse_args()

    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    rank, size = comm.Get_rank(), comm.Get_size()
    n = int(a.n)
    say = print if rank == 0 else (lambda *_, **__: None)

    if a.bw is None:
        say(
            f"STREAM-like kernels: {size} rank(s) at once, {n:.3g} float64 per array "
            f"({3 * n * 8 / 1e9:.2f} GB per rank), best of {a.repeat}"
        )
        t0 = time.perf_counter()
        st = measure_stream(comm, n, a.repeat)
        say(
            f"{'kernel':<7} {'B/elem':>9} {'per rank GB/s':>20} {'spread':>6} {'total GB/s':>11} "
            f"{'total +WA':>10} {'best alone GB/s':>20}"
        )
        for name, s in st.items():
            ranks = " ".join(f"{g:.2f}" for g in s["per_rank_GBs"])
            alone = " ".join(f"{g:.2f}" for g in s["per_rank_best_GBs"])
            say(
                f"{name:<7} {s['bytes_per_element']:>4} ({s['bytes_per_element_wa']:>2}) "
                f"{ranks:>20} {s['spread']:>6.2f} {s['total_GBs']:>11.2f} "
                f"{s['total_GBs_wa']:>10.2f} {alone:>20}"
            )
        say(
            f"({time.perf_counter() - t0:.1f} s. B/elem: STREAM count, in brackets with "
            "write-allocate. per rank and total: the repeat in which the slowest rank was "
            "fastest; spread: slowest/fastest rank in it; best alone: every rank's best "
            "repeat. GB/s in STREAM bytes unless +WA)"
        )
        bw_total = st["triad"]["total_GBs"]
        bw_total_wa = st["triad"]["total_GBs_wa"]
    else:
        st = None
        bw_total = a.bw * size
        bw_total_wa = bw_total * 32 / 24
        say(f"triad bandwidth given: {a.bw:g} GB/s per rank (not measured)")

    dv = measure_divider(comm)
    say(f"\ndivider (L1-resident, {size} rank(s) at once, ns per element):")
    say(
        f"  sqrt + div, scalar : {dv['sqrt_div_scalar_ns']:.3f} ns   {dv['asm']['sqrt_div_scalar']}"
    )
    say(
        f"  sqrt + div, vector : {dv['sqrt_div_vector_ns']:.3f} ns   {dv['asm']['sqrt_div_vector']}"
    )
    say(f"  div alone, scalar  : {dv['div_scalar_ns']:.3f} ns")
    say(f"  div alone, vector  : {dv['div_vector_ns']:.3f} ns")

    model = {}
    for kind in LATTICES:
        rows = step_bytes(kind)
        tot = totals(rows)
        if rank == 0:
            _print_bytes(kind, rows)
        fl = step_flops(kind)
        ceil = {
            "min_stream": bw_total * 1e9 / tot["min"],
            "min_wa": bw_total_wa * 1e9 / tot["min_wa"],
            "coded_wa": bw_total_wa * 1e9 / tot["coded"],
        }
        # the vectorised runs: bonds and the fused leapfrog's f / m are vector loops
        t_div = (
            fl["sqrt"] * dv["sqrt_div_vector_ns"] + (fl["div"] - fl["sqrt"]) * dv["div_vector_ns"]
        )
        compute = size / (t_div * 1e-9)
        model[kind] = {
            "bytes": tot,
            "flops": fl,
            "bw_ceiling": ceil,
            "divider_ns": t_div,
            "divider_ceiling": compute,
        }
        say(f"bandwidth ceiling on {size} rank(s), particle-steps/s:")
        say(
            f"  min bytes {tot['min']:>4} B / triad {bw_total:6.2f} GB/s (STREAM bytes) "
            f"= {ceil['min_stream']:.3g}"
        )
        say(
            f"  min+WA    {tot['min_wa']:>4} B / triad {bw_total_wa:6.2f} GB/s (with WA)      "
            f"= {ceil['min_wa']:.3g}"
        )
        say(
            f"  as coded  {tot['coded']:>4} B / triad {bw_total_wa:6.2f} GB/s (with WA)      "
            f"= {ceil['coded_wa']:.3g}"
        )
        say(
            f"work per particle-step: {fl['bonds']} bonds (push), {fl['flops']} flops "
            f"({fl['flops_bond']} bonds + {fl['flops_leapfrog']} leapfrog), "
            f"{fl['sqrt']} sqrt, {fl['div']} div"
        )
        say(
            f"divider-bound compute ceiling (vectorised, as pmpar's runs compile): "
            f"{fl['sqrt']} x {dv['sqrt_div_vector_ns']:.2f} + {fl['div'] - fl['sqrt']} x "
            f"{dv['div_vector_ns']:.2f} ns = {t_div:.1f} ns per particle-step per core "
            f"-> {compute:.3g} particle-steps/s on {size} rank(s) (an estimate: "
            f"the other {fl['flops']} flops, loads and branches are assumed to overlap)"
        )

    rec = {
        "benchmark": "stream",
        "ranks": size,
        "elements": n,
        "repeat": a.repeat,
        "stream": st,
        "bw_given_GBs_per_rank": a.bw,
        "divider": dv,
        "model": model,
    }
    if a.rate is not None:
        m = model[a.kind]
        say(
            f"\n--rate {a.rate:.3g} particle-steps/s ({a.kind}, {size} rank(s)) = "
            f"{1e9 * size / a.rate:.1f} ns per particle-step per core:"
        )
        for key, label, nbytes in (
            ("min_stream", "min bytes, STREAM bw", m["bytes"]["min"]),
            ("min_wa", "min bytes + WA", m["bytes"]["min_wa"]),
            ("coded_wa", "as coded + WA", m["bytes"]["coded"]),
        ):
            say(
                f"  {100 * a.rate / m['bw_ceiling'][key]:5.1f} % of the bandwidth ceiling "
                f"({label}: {m['bw_ceiling'][key]:.3g}); that many bytes at this rate are "
                f"{a.rate * nbytes / 1e9:.2f} GB/s"
            )
        say(
            f"  {100 * a.rate / m['divider_ceiling']:5.1f} % of the divider-bound ceiling "
            f"({m['divider_ceiling']:.3g})"
        )
        rec["rate"] = a.rate
        rec["rate_kind"] = a.kind
    if rank == 0:
        from _common import record

        record(rec, a.json)


if __name__ == "__main__":
    main()
