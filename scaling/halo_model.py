"""Halo volume, messages and exchange time: slabs vs pencils (2D grid) vs blocks (3D grid).

usage: python scaling/halo_model.py [--case cube:1e8 --case wall3d:r0=1e-3 ...]
       [--w 1.4] [--latency 1.5e-6] [--bandwidth 10e9] [--rate 1e7]
       [--plot halo.png] [--json scaling/results/halo_model.json]
       mpirun -n 2 python scaling/halo_model.py --measure ...   (ping-pong first)

pmpar cuts the body into slabs along its longest axis; every step each rank
receives the positions of the particles within ``w = r_t + skin`` of its two
faces from its two neighbours, and a slab must be at least ``w`` thick
(``pmpar.comm.decomp.SlabDecomposition`` refuses thinner inner slabs). This
script models, for a body of ``N`` particles on ``P`` ranks, what that costs
and what a 2D (pencil) or 3D (block) grid of sub-domains would cost instead.

Geometry (continuum: particles per volume ``n``; FCC ``n = sqrt(2) / r0^3``,
triangular ``n = 2 / (sqrt(3) r0^2)`` per area). A grid ``P_1 x P_2 [x P_3]``
cuts the box into sub-domains of sides ``s_k = L_k / P_k``; an inner rank's
halo is the shell of thickness ``w`` on each cut face, *including* the edges
and corners, because nearest-neighbour bonds of FCC and triangular lattices
point diagonally (an FCC bond has components along two or three axes at
once): ghosts = ``n (prod_k (s_k + e_k) - prod_k s_k)`` with ``e_k = 2 w``
(``w`` if ``P_k = 2``, 0 if ``P_k = 1``). Summed over all ranks this is
``n (prod_k (L_k + 2 (P_k - 1) w) - prod_k L_k)``. Every sub-domain must be at
least ``w`` thick along each cut axis (ghosts from the next rank only).

Messages per rank per step: a slab 2; a grid needs every neighbour its shell
touches: 8 in a 2D grid (4 faces + 4 corners), 26 in a 3D grid, unless the
exchange is staged one axis after the other (the second phase forwards what
the first brought, which fills the edges and corners): 2 messages per cut
axis, so 4 (pencil) or 6 (block). Times use the staged counts; the direct
counts are listed too.

Time per step of the exchange: ``t = m alpha + B / beta`` (``m`` messages and
``B`` bytes sent per rank, 24 B per ghost position in 3D and 16 B in 2D; no
overlap between messages and none with compute, although pmpar overlaps the
slab exchange with its push rows: an upper bound). Compute time per step:
``(N / P) / rate``. ``alpha``, ``beta`` default to assumed InfiniBand-class
values (1.5 us, 10 GB/s per rank); ``--measure`` measures them on this machine
with an mpi4py ping-pong between ranks 0 and 1 (shared memory here, not a
network) and adds the model with the measured values.

Layers are whole lattice planes (``--continuum``: exactly ``w``): a cut lies
half-way between two planes, and the planes closer than ``w`` are sent, e.g.
3 FCC planes (1.5 r0) across x for ``w = 1.4 r0``, 2 triangular rows
(1.73 r0) across y. This reproduces pmpar's ghost counts to < 1 % (the
benchmark blocks of scaling/_common.py, 3e5 particles on 2 ranks, w = 1.4 r0:
FCC 3823 and 3836 ghosts, model 3815, continuum 3561; triangular 442 and 443,
model 442).

Also listed: the share of owned rows that must *pull* (compute all ``z``
bonds themselves instead of ``z/2`` by push) because they have a bond to a
ghost: the planes within the largest bond component normal to a cut
(``r0`` across x, ``0.87 r0`` across y, ``0.82 r0`` across z in FCC): the
redundant bond work of the decomposition (same FCC block: 2553 pull rows per
rank, model 2543; triangular 295, model 295).

Switch points: the first P (of the list) at which the ghost/owned ratio, or
the halo time / compute time, passes ``--threshold`` (10 %), and the largest
P at which the decomposition is possible at all.
"""

from __future__ import annotations

import argparse
import itertools
import math
import time

import numpy as np

#: name -> (lattice, box [m]); the paper's 2D wall cross-section is 0.30 x 1.20 m
SHAPES = {
    "cube": ("fcc", (1.0, 1.0, 1.0)),
    "block": ("fcc", (2.0, 1.0, 0.5)),
    "wall3d": ("fcc", (1.0, 1.0, 0.1)),
    "wall2d": ("triangular", (0.30, 1.20)),
    "plate2d": ("triangular", (1.0, 1.0)),
}

#: spacing of the lattice planes along x, y[, z] [r0] (pmpar.lattice: x along a
#: nearest-neighbour row; FCC layers stacked along z) and the largest bond
#: component along each axis [r0]
PLANES = {
    "fcc": ((0.5, math.sqrt(3.0) / 6.0, math.sqrt(2.0 / 3.0)), (1.0, math.sqrt(3.0) / 2.0,
            math.sqrt(2.0 / 3.0))),
    "triangular": ((0.5, math.sqrt(3.0) / 2.0), (1.0, math.sqrt(3.0) / 2.0)),
}  # fmt: skip

DEFAULT_CASES = ("cube:1e8", "cube:1e9", "wall3d:r0=1e-3", "wall3d:r0=5e-3", "wall2d:r0=5e-5")


def density(kind: str, r0: float) -> float:
    """Particles per m^3 (fcc) or per m^2 (triangular) at nearest-neighbour distance ``r0`` [m]."""
    if kind == "fcc":
        return math.sqrt(2.0) / r0**3
    return 2.0 / (math.sqrt(3.0) * r0**2)


def parse_case(spec: str) -> dict:
    """A body from ``SHAPE:N`` or ``SHAPE:r0=R``; SHAPE a name of :data:`SHAPES` or ``AxBxC``.

    Parameters
    ----------
    spec : str
        E.g. ``cube:1e8`` (box 1 m, r0 chosen for 1e8 particles),
        ``wall3d:r0=1e-3`` (1 x 1 x 0.1 m at r0 = 1 mm), ``0.3x1.2:r0=5e-4``
        (2 numbers: a triangular 2D body [m]).

    Returns
    -------
    dict
        ``name``, ``kind``, ``box`` [m], ``r0`` [m], ``n`` (particle count).
    """
    shape, _, size = spec.partition(":")
    if shape in SHAPES:
        kind, box = SHAPES[shape]
    else:
        box = tuple(float(v) for v in shape.split("x"))
        kind = "fcc" if len(box) == 3 else "triangular"
    vol = math.prod(box)
    if size.startswith("r0="):
        r0 = float(size[3:])
        n = density(kind, r0) * vol
    else:
        n = float(size or 1e8)
        d = len(box)
        # n = density(kind, r0) vol, density ~ c / r0^d
        r0 = (density(kind, 1.0) * vol / n) ** (1.0 / d)
    return {"name": spec, "kind": kind, "box": box, "r0": r0, "n": n}


def grids(p: int, dim: int, max_axes: int):
    """All ``(P_1, ..., P_dim)`` with product ``p`` and at most ``max_axes`` factors > 1."""
    divisors = [k for k in range(1, p + 1) if p % k == 0]
    for g in itertools.product(divisors, repeat=dim):
        if math.prod(g) == p and sum(k > 1 for k in g) <= max_axes:
            yield g


def layer(kind: str, axis: int, width: float, continuum: bool = False) -> float:
    """Thickness [r0] of the whole lattice planes within ``width`` [r0] of a cut along ``axis``.

    pmpar places a cut half-way between two planes, so the planes at
    ``(k + 1/2) spacing < width`` are in the layer: ``floor(width / spacing + 1/2)``
    planes. ``continuum``: just ``width``.
    """
    if continuum:
        return width
    dz = PLANES[kind][0][axis]
    return math.floor(width / dz + 0.5) * dz


def evaluate(
    case: dict, grid: tuple, w: float, net: dict, rate: float, continuum: bool = False
) -> dict:
    """Ghosts, messages and exchange time of one grid of sub-domains.

    Parameters
    ----------
    case : dict
        From :func:`parse_case`.
    grid : tuple of int
        Ranks along each axis.
    w : float
        Halo width [r0].
    net : dict
        ``alpha`` (latency per message [s]) and ``beta`` (bandwidth per rank [B/s]).
    rate : float
        Particle-steps per second per rank (compute).
    continuum : bool
        Layers exactly ``w`` (and the bond reach) thick instead of whole planes.

    Returns
    -------
    dict
        ``grid``, ``ranks``, ``side_r0`` (sub-domain sides [r0]), ``feasible``,
        ``owned``, ``ghosts`` (max rank), ``ghosts_total``, ``ratio`` (ghosts /
        owned, max rank), ``msgs`` (staged), ``msgs_direct``, ``bytes`` (sent per
        rank per step [B]), ``t_halo`` / ``t_halo_direct`` [s], ``t_compute`` [s],
        ``frac`` / ``frac_direct`` (halo / compute), ``pull`` (owned rows that pull).
    """
    r0 = case["r0"]
    box = np.array(case["box"]) / r0  # in r0
    g = np.array(grid)
    p = int(g.prod())
    dens = density(case["kind"], 1.0)  # per r0^d
    side = box / g
    dim = len(box)
    kind = case["kind"]
    wk = np.array([layer(kind, k, w, continuum) for k in range(dim)])  # halo layer per axis
    # owned rows with a bond across a cut: the planes within the largest bond component
    reach = np.array(PLANES[kind][1])
    bk = np.array([layer(kind, k, reach[k] + 1e-9, continuum) for k in range(dim)])
    nb = np.minimum(g - 1, 2)  # neighbours of an inner rank along each axis
    ghosts = dens * (np.prod(side + nb * wk) - np.prod(side))
    total = dens * (np.prod(box + 2 * (g - 1) * wk) - np.prod(box))
    owned = case["n"] / p
    msgs = int(nb.sum())
    direct = int(np.prod(1 + nb) - 1)
    per_ghost = 8 * len(box)
    nbytes = ghosts * per_ghost
    t_halo = msgs * net["alpha"] + nbytes / net["beta"]
    t_direct = direct * net["alpha"] + nbytes / net["beta"]
    t_comp = owned / rate
    pull = 1.0 - np.prod(np.clip(1.0 - nb * bk / side, 0.0, 1.0))
    feasible = bool(np.all(side[g > 1] >= w))
    return {
        "grid": "x".join(str(int(k)) for k in g),
        "ranks": p,
        "side_r0": [float(s) for s in side],
        "feasible": feasible,
        "owned": owned,
        "ghosts": float(ghosts),
        "ghosts_total": float(total),
        "ratio": float(ghosts / owned),
        "msgs": msgs,
        "msgs_direct": direct,
        "bytes": float(nbytes),
        "t_halo": t_halo,
        "t_halo_direct": t_direct,
        "t_compute": t_comp,
        "frac": t_halo / t_comp,
        "frac_direct": t_direct / t_comp,
        "pull": float(pull),
    }


def decompositions(
    case: dict, p: int, w: float, net: dict, rate: float, continuum: bool = False
) -> dict:
    """Slab (pmpar: the longest axis), best pencil (<= 2 cut axes) and best block (<= 3).

    "Best": feasible first, then the fewest ghosts on the busiest rank. A 2D
    body has slab and pencil (its 2D grid) only.
    """
    dim = len(case["box"])
    axis = int(np.argmax(case["box"]))  # pmpar.body.choose_axis
    slab = tuple(p if k == axis else 1 for k in range(dim))
    out = {"slab": evaluate(case, slab, w, net, rate, continuum)}
    for name, axes in (("pencil", 2), ("block", 3)):
        if axes > dim:
            continue
        cand = [evaluate(case, g, w, net, rate, continuum) for g in grids(p, dim, axes)]
        out[name] = min(cand, key=lambda e: (not e["feasible"], e["ghosts"]))
    return out


def switch_points(rows: dict, threshold: float) -> dict:
    """First P where ratio / halo fraction / pull share pass ``threshold``; largest feasible P.

    Parameters
    ----------
    rows : dict
        ``P -> decompositions(...)``.
    threshold : float
        E.g. 0.1.

    Returns
    -------
    dict
        Per decomposition: ``ratio``, ``frac``, ``pull`` (first possible P of
        the list above the threshold, ``None`` if none), ``max_feasible``
        (largest P of the list that is possible), ``first_infeasible``,
        ``good_up_to`` (largest P below which ratio and frac stay under the
        threshold and the decomposition is possible).
    """
    ps = sorted(rows)
    out = {}
    for dec in rows[ps[0]]:
        first = {}
        feas = [p for p in ps if rows[p][dec]["feasible"]]
        for key in ("ratio", "frac", "pull"):
            first[key] = next((p for p in feas if rows[p][dec][key] > threshold), None)
        infeasible = next((p for p in ps if not rows[p][dec]["feasible"]), None)
        bad = [v for v in (first["ratio"], first["frac"], infeasible) if v is not None]
        stop = min(bad) if bad else None
        good = [p for p in ps if stop is None or p < stop]
        first["max_feasible"] = max(feas) if feas else None
        first["first_infeasible"] = infeasible
        first["good_up_to"] = max(good) if good else None
        out[dec] = first
    return out


# --------------------------------------------------------------------------
# ping-pong
# --------------------------------------------------------------------------
def pingpong(comm, max_bytes: int = 16 << 20, budget: float = 0.1, batch: float = 2e-3) -> dict:
    """Half round-trip time between ranks 0 and 1 for 8 B .. ``max_bytes``.

    Parameters
    ----------
    comm : mpi4py.MPI.Comm
        At least 2 ranks; ranks >= 2 only join the barriers.
    max_bytes : int
        Largest message [B].
    budget : float
        About this many seconds per message size [s].
    batch : float
        About this long a timed batch of round trips [s]; the best batch counts
        (short batches: on a shared machine some batch is not interrupted).

    Returns
    -------
    dict
        ``sizes`` [B], ``t`` (best half round trip [s]), ``GBs`` (size / t
        [1e9 B/s]), ``alpha`` (the 8 B time [s]) and ``beta`` (the largest size /
        (t - alpha) [B/s]); meaningful on rank 0.
    """
    from mpi4py import MPI

    rank = comm.Get_rank()
    sizes = []
    s = 8
    while s <= max_bytes:
        sizes.append(s)
        s *= 4
    if sizes[-1] != max_bytes:
        sizes.append(max_bytes)
    buf = np.zeros(max_bytes, dtype=np.uint8)

    def run(msg, n):
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(n):
            if rank == 0:
                comm.Send([msg, MPI.BYTE], 1, 7)
                comm.Recv([msg, MPI.BYTE], 1, 7)
            elif rank == 1:
                comm.Recv([msg, MPI.BYTE], 0, 7)
                comm.Send([msg, MPI.BYTE], 0, 7)
        return comm.bcast((time.perf_counter() - t0) / n / 2, root=0)

    run(buf[:8], 1000)  # connection set up, code paths warm
    times = []
    for size in sizes:
        msg = buf[:size]
        dt = min(run(msg, 3) for _ in range(2))  # warm-up and calibration
        reps = int(min(10000, max(1, batch / (2 * dt))))
        batches = int(min(50, max(5, budget / (2 * dt * reps))))
        times.append(min(run(msg, reps) for _ in range(batches)))
    t = np.array(times)
    alpha = float(t[0])
    beta = float(sizes[-1] / max(t[-1] - alpha, 1e-12))
    return {
        "sizes": sizes,
        "t": [float(v) for v in t],
        "GBs": [float(s / v / 1e9) for s, v in zip(sizes, t, strict=True)],
        "alpha": alpha,
        "beta": beta,
    }


# --------------------------------------------------------------------------
# output
# --------------------------------------------------------------------------
def _fmt_p(p):
    return "-" if p is None else str(p)


def print_case(case: dict, rows: dict, w: float, net: dict, rate: float) -> None:
    r0 = case["r0"]
    box_r0 = " x ".join(f"{b / r0:.4g}" for b in case["box"])
    axis = int(np.argmax(case["box"]))
    l_axis = case["box"][axis] / r0
    print(
        f"\n=== {case['name']}: {case['kind']}, box {' x '.join(f'{b:g}' for b in case['box'])} m"
        f" = {box_r0} r0, r0 = {r0 * 1e3:.4g} mm, N = {case['n']:.3g}; w = {w:g} r0; "
        f"alpha = {net['alpha'] * 1e6:.3g} us, beta = {net['beta'] / 1e9:.3g} GB/s "
        f"({net['label']}); compute {rate:.3g} particle-steps/s per rank"
    )
    print(
        f"slabs along {'xyz'[axis]} ({l_axis:.4g} r0): possible up to P = "
        f"{int(l_axis // w)} (slab >= w); ghost/owned = 2 w / slab thickness"
    )
    decs = list(rows[min(rows)])
    head = f"{'P':>5} {'owned':>9} {'t_comp':>8} |"
    for dec in decs:
        head += (
            f" {dec + ' grid':>12} {'thick':>6} {'ghosts':>8} {'total':>8} {'g/o%':>6} {'msg':>5} "
        )
        head += f"{'t_halo':>8} {'halo%':>6} {'pull%':>5} |"
    print(head)
    for p in sorted(rows):
        e0 = rows[p][decs[0]]
        line = f"{p:>5} {e0['owned']:>9.3g} {_t(e0['t_compute']):>8} |"
        for dec in decs:
            e = rows[p][dec]
            thick = min(s for s, k in zip(e["side_r0"], e["grid"].split("x"), strict=True)
                        if int(k) > 1) if p > 1 else math.inf  # fmt: skip
            mark = "" if e["feasible"] else "!"
            line += (
                f" {e['grid'] + mark:>12} {thick:>6.3g} {e['ghosts']:>8.3g} "
                f"{e['ghosts_total']:>8.3g} "
                f"{100 * e['ratio']:>6.3g} {e['msgs']:>2}/{e['msgs_direct']:<2} "
                f"{_t(e['t_halo']):>8} {100 * e['frac']:>6.3g} {100 * e['pull']:>5.3g} |"
            )
        print(line)
    print(
        "thick: thinnest sub-domain side [r0] (! = thinner than w: not possible); "
        "ghosts: busiest rank; total: all ranks; msg: staged/direct messages per rank per step; "
        "t_halo: staged; pull%: owned rows with a bond to a ghost"
    )


def _t(sec: float) -> str:
    if sec >= 1:
        return f"{sec:.3g}s"
    if sec >= 1e-3:
        return f"{sec * 1e3:.3g}ms"
    return f"{sec * 1e6:.3g}us"


def print_switch(case: dict, sw: dict, threshold: float, net: dict) -> list[str]:
    """Print and return the switch-point sentences of one case."""
    pct = f"{100 * threshold:g} %"
    lines = []
    for dec, s in sw.items():
        lines.append(
            f"  {dec:<6}: possible up to P = {_fmt_p(s['max_feasible'])}; above {pct} from "
            f"P = ...: ghost/owned {_fmt_p(s['ratio'])}, halo time / compute "
            f"{_fmt_p(s['frac'])}, pull rows {_fmt_p(s['pull'])}; good (ghost/owned and "
            f"halo time < {pct}, possible) up to P = {_fmt_p(s['good_up_to'])}"
        )
    lines.append(f"  ('-': not above {pct} at any possible P of the list)")
    print(
        f"switch points, {case['name']} ({net['label']}: alpha = {net['alpha'] * 1e6:.3g} us, "
        f"beta = {net['beta'] / 1e9:.3g} GB/s):"
    )
    for line in lines:
        print(line)
    return lines


def plot(path: str, results: list, threshold: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig, axes = plt.subplots(n, 2, figsize=(11, 3.2 * n), squeeze=False)
    colors = {"slab": "C0", "pencil": "C1", "block": "C2"}
    for row, res in enumerate(results):
        case = res["case"]
        for col, key in enumerate(("ratio", "frac")):
            ax = axes[row][col]
            for net_i, (label, rows) in enumerate(res["nets"].items()):
                ps = sorted(int(p) for p in rows)
                for dec in rows[ps[0]]:
                    ys = [rows[p][dec][key] if rows[p][dec]["feasible"] else np.nan for p in ps]
                    if key == "ratio" and net_i > 0:
                        continue  # the ratio does not depend on the network
                    ax.plot(
                        ps, ys, color=colors[dec], ls="-" if net_i == 0 else ":",
                        marker="o" if net_i == 0 else None, ms=3,
                        label=dec if key == "ratio" else f"{dec} ({label})",
                    )  # fmt: skip
            ax.axhline(threshold, color="k", lw=0.8, ls="--")
            ax.set_xscale("log", base=2)
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
            ax.set_xlabel("ranks P")
            ax.set_ylabel("ghosts / owned" if key == "ratio" else "halo time / compute time")
            ax.set_title(
                f"{case['name']}: N = {case['n']:.3g}, r0 = {case['r0'] * 1e3:.3g} mm", fontsize=9
            )
            ax.legend(fontsize=7)
    fig.suptitle("slab (pmpar) vs pencil vs block; missing points: sub-domain thinner than w")
    fig.tight_layout(rect=(0, 0, 1, 0.98))
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", action="append", default=None,
                    help=f"SHAPE:N or SHAPE:r0=R (shapes {', '.join(SHAPES)} or AxBxC [m]); "
                         f"repeatable; default {' '.join(DEFAULT_CASES)}")  # fmt: skip
    ap.add_argument("--w", type=float, default=1.4, help="halo width r_t + skin [r0]")
    ap.add_argument("--continuum", action="store_true",
                    help="halo layers exactly w thick (default: whole lattice planes)")  # fmt: skip
    ap.add_argument("--latency", type=float, default=1.5e-6, help="assumed alpha [s]")
    ap.add_argument("--bandwidth", type=float, default=10e9, help="assumed beta [B/s] per rank")
    ap.add_argument("--rate", type=float, default=1e7, help="particle-steps/s per rank")
    ap.add_argument("--pmax", type=int, default=4096, help="P = 2, 4, ..., pmax")
    ap.add_argument("--threshold", type=float, default=0.1)
    ap.add_argument("--measure", action="store_true", help="ping-pong ranks 0 and 1 first")
    ap.add_argument("--max-bytes", type=int, default=16 << 20, help="largest ping-pong message")
    ap.add_argument("--quiet", action="store_true", help="switch points only, no tables")
    ap.add_argument("--plot", default=None, help="PNG of ghost/owned and halo fraction vs P")
    ap.add_argument("--json", default=None, help="append the record (JSON line) to this file")
    a = ap.parse_args()

    nets = {
        "assumed": {
            "alpha": a.latency,
            "beta": a.bandwidth,
            "label": "assumed cluster values",
        }
    }
    measured = None
    if a.measure:
        from mpi4py import MPI

        comm = MPI.COMM_WORLD
        if comm.Get_size() < 2:
            raise SystemExit("--measure needs 2 ranks: mpirun -n 2 python scaling/halo_model.py")
        measured = pingpong(comm, a.max_bytes)
        if comm.Get_rank() != 0:
            return
        print("ping-pong, ranks 0 and 1 on this machine (half round trip, best batch):")
        print(f"{'bytes':>10} {'t [us]':>10} {'GB/s':>8}")
        for s, t, g in zip(measured["sizes"], measured["t"], measured["GBs"], strict=True):
            print(f"{s:>10} {t * 1e6:>10.3g} {g:>8.3g}")
        peak = int(np.argmax(measured["GBs"]))
        print(
            f"alpha = {measured['alpha'] * 1e6:.3g} us (8 B), beta = "
            f"{measured['beta'] / 1e9:.3g} GB/s ({measured['sizes'][-1]} B; peak "
            f"{measured['GBs'][peak]:.3g} GB/s at {measured['sizes'][peak]} B)"
        )
        nets["measured"] = {
            "alpha": measured["alpha"],
            "beta": measured["beta"],
            "label": "measured here, shared memory",
        }

    ps = [2**k for k in range(1, int(math.log2(a.pmax)) + 1)]
    cases = [parse_case(s) for s in (a.case or DEFAULT_CASES)]
    results = []
    summary = []
    for case in cases:
        res = {"case": case, "nets": {}, "switch": {}}
        for label, net in nets.items():
            rows = {p: decompositions(case, p, a.w, net, a.rate, a.continuum) for p in ps}
            res["nets"][label] = rows
            res["switch"][label] = switch_points(rows, a.threshold)
            if not a.quiet and label == "assumed":
                print_case(case, rows, a.w, net, a.rate)
        for label, net in nets.items():
            lines = print_switch(case, res["switch"][label], a.threshold, net)
            summary.append((case["name"], label, lines))
        results.append(res)

    if a.plot:
        plot(a.plot, results, a.threshold)
        print(f"plot: {a.plot}")

    from _common import record

    record(
        {
            "benchmark": "halo_model",
            "w_r0": a.w,
            "continuum": a.continuum,
            "rate_per_rank": a.rate,
            "threshold": a.threshold,
            "nets": {k: {"alpha": v["alpha"], "beta": v["beta"]} for k, v in nets.items()},
            "pingpong": measured,
            "cases": [
                {
                    "case": r["case"],
                    "switch": r["switch"],
                }
                | (
                    {  # the full tables only into a file
                        "rows": {
                            label: {str(p): rows[p] for p in rows}
                            for label, rows in r["nets"].items()
                        }
                    }
                    if a.json
                    else {}
                )
                for r in results
            ],
        },
        a.json,
    )


if __name__ == "__main__":
    main()
