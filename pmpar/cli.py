"""``pmpar run | lab | info | calibrate | plot | export | animate | sweep``.

User errors (:class:`pmpar.errors.PmparError`) print one line on rank 0 and
exit with status 2 on every rank; they are raised identically on all ranks
(the deck is read and checked everywhere; collective checks use
``Allreduce``), so no rank is left waiting. Any other exception aborts the
whole MPI job (``MPI_Abort``), never a deadlock.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import PmparError


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit status 2 like every user error."""

    def error(self, message):
        raise PmparError(f"{self.prog}: {message} (see '{self.prog} --help')")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="pmpar", description="Parallel Particle Modeling (PM)")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a deck (under mpirun for several ranks)")
    r.add_argument("deck", help="TOML input deck")
    r.add_argument("-o", "--outdir", default=None, help="output directory (default: deck name)")
    r.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a deck key (repeatable), e.g. --set run.steps=100",
    )
    r.add_argument(
        "--unsafe-dt",
        action="store_true",
        help="accept an explicit run.dt above the stability limit",
    )
    r.add_argument(
        "--overwrite", action="store_true", help="replace an existing output directory's results"
    )
    r.add_argument("--quiet", action="store_true", help="no thermo lines")
    r.add_argument(
        "--restart",
        metavar="CHECKPOINT",
        default=None,
        help="continue from OUTDIR/checkpoint.h5 (any number of ranks), appending to its run",
    )
    sub.add_parser("info", help="versions, MPI library, parallel HDF5, numba threads")
    sub.add_parser("calibrate", help="PM force-law calibration (Eqs. 2-14)", add_help=False)
    sub.add_parser(
        "lab",
        help="quasi-static tension/compression test of a material (pmpar lab --help)",
        add_help=False,
    )
    sub.add_parser("plot", help="PNG pictures of a run (pmpar plot OUTDIR --help)", add_help=False)
    sub.add_parser(
        "export",
        help="a run as GSD or extended XYZ for OVITO (pmpar export OUTDIR --help)",
        add_help=False,
    )
    sub.add_parser(
        "animate",
        help="a GIF or MP4 of a run (pmpar animate OUTDIR --help)",
        add_help=False,
    )
    sub.add_parser(
        "sweep", help="run a parameter sweep (pmpar sweep SWEEP.toml --help)", add_help=False
    )
    return ap


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "calibrate":
        return _guard(lambda: _calibrate(argv[1:]))
    if argv and argv[0] == "lab":
        from . import lab

        return _guard(lambda: lab.main(argv[1:]))
    if argv and argv[0] == "sweep":
        from . import sweep

        return _guard(lambda: sweep.main(argv[1:]))
    if argv and argv[0] == "plot":
        from .io import plot

        return _guard(lambda: plot.main(argv[1:]))
    if argv and argv[0] == "export":
        from .io import export

        return _guard(lambda: export.main(argv[1:]))
    if argv and argv[0] == "animate":
        from .io import animate

        return _guard(lambda: animate.main(argv[1:]))
    try:
        args = _parser().parse_args(argv)
    except PmparError as e:
        err = e
        return _guard(lambda: _raise(err))
    if args.command == "info":
        return _guard(_info)
    return _guard(lambda: _run(args))


def _raise(e):
    raise e


def _guard(fn) -> int:
    try:
        return int(fn() or 0)
    except PmparError as e:
        from mpi4py import MPI

        rank = MPI.COMM_WORLD.Get_rank()
        if rank == 0 or not e.collective:
            where = "" if e.collective or MPI.COMM_WORLD.Get_size() == 1 else f"rank {rank}: "
            print(f"pmpar: error: {where}{e}", file=sys.stderr, flush=True)
        if not e.collective and MPI.COMM_WORLD.Get_size() > 1:
            # the other ranks may be waiting for this one in a collective call
            MPI.COMM_WORLD.Abort(e.exit_status)
        return e.exit_status


def _calibrate(argv) -> int:
    from . import calibrate

    return calibrate.main(argv)


def _info() -> int:
    import h5py
    import numba
    import numpy
    from mpi4py import MPI

    from . import __version__

    if MPI.COMM_WORLD.Get_rank() != 0:
        return 0
    lib = MPI.Get_library_version().splitlines()[0].strip()
    print(f"pmpar {__version__}")
    print(f"python {sys.version.split()[0]}, numpy {numpy.__version__}, numba {numba.__version__}")
    print(f"mpi4py {__import__('mpi4py').__version__}, MPI {MPI.Get_version()}: {lib}")
    print(f"ranks in this job: {MPI.COMM_WORLD.Get_size()}")
    mpi = h5py.get_config().mpi
    print(
        f"h5py {h5py.__version__}, HDF5 {h5py.version.hdf5_version}, parallel (MPI): "
        f"{'yes' if mpi else 'NO - parallel output impossible'}"
    )
    print(
        f"numba threads: {numba.config.NUMBA_NUM_THREADS} (NUMBA_NUM_THREADS), "
        f"threading layer: {numba.config.THREADING_LAYER}"
    )
    return 0 if mpi else 1


def _run(args) -> int:
    from mpi4py import MPI

    from . import deck as deckmod
    from .comm.launch import check_world
    from .runner import run_deck
    from .sim import excepthook_abort

    comm = MPI.COMM_WORLD
    excepthook_abort(comm)
    check_world(comm)
    d = deckmod.load(args.deck, args.sets)
    if args.restart:
        outdir = Path(args.outdir) if args.outdir else Path(args.restart).parent
    else:
        outdir = Path(args.outdir) if args.outdir else Path(Path(args.deck).stem)
    sim, path, last = run_deck(
        d, outdir, comm, overwrite=args.overwrite, restart=args.restart,
        unsafe_dt=args.unsafe_dt, log=None if args.quiet else print,
    )  # fmt: skip
    if comm.Get_rank() == 0:
        print(f"results: {path}  ({last['broken_bonds']} bonds broken)", flush=True)
    return 0
