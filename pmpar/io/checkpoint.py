"""Checkpoint and restart on any number of ranks.

``OUTDIR/checkpoint.h5`` holds everything a run needs to go on bitwise as if
it had never stopped: per particle (rows = global id) position ``x_k``,
half-step velocity ``v_{k-1/2}``, material, lattice key (which names the
particle's site, hence its reference position and its bond partners), bond
states, original bond counts and boundary index; and the step,
``dt``, the global broken-bond count, fracture energy and external work, and
how far ``particles.h5`` had got. Random numbers are a pure function of
(seed, id), so there is no generator state to keep.

It is written collectively to ``checkpoint.h5.tmp`` and then renamed, so a
kill at any moment leaves the previous checkpoint whole.

On restart every rank reads an equal block of rows, whatever the number of
ranks that wrote them, and migration sends each particle to the slab that
holds it now; the first step then rebuilds ghosts as usual.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np
from mpi4py import MPI

from .. import __version__
from ..comm.store import TRAVEL
from ..errors import OutputError, RestartError
from .parallel import write_rows

FORMAT = "pmpar-checkpoint"
#: 2: lattice keys instead of partner ids and reference positions; 3: the energy
#: ledger (E0, the largest work so far, the work of every mechanism); 4: the energy
#: run.damping has taken out (``damping_work``); 5: the energy contact.friction has
#: taken out (``friction_work``)
FORMAT_VERSION = 5
#: formats read besides FORMAT_VERSION: 4 lacks only ``friction_work``, which a run
#: written by a pmpar without friction has not got (0)
READS = (4, 5)
#: deck sections that must be the same to continue a run (run, output and the
#: measurements, probe and monitor, may change)
PHYSICS = (
    "lattice", "material", "region", "boundary", "initial", "decomposition", "load", "contact",
)  # fmt: skip


def _sections(deck) -> dict:
    return {k: json.dumps(deck.raw.get(k), sort_keys=True, default=str) for k in PHYSICS}


def write(sim, path: Path, resume_point: dict) -> None:
    """Write a checkpoint of ``sim`` (collective): tmp file, then rename."""
    comm = sim.comm
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    st = sim.store
    n = st.n_owned
    works = [ld.work_local for ld in sim.forcing]
    tot = np.array(
        [float(sim.broken_local), sim.e_broken_local, sim.w_bc_local, sim.w_damp_local,
         sim.w_fric_local] + works
    )  # fmt: skip
    glob = np.empty_like(tot)
    comm.Allreduce(tot, glob, op=MPI.SUM)
    err = None
    try:
        with h5py.File(tmp, "w", driver="mpio", comm=comm) as f:
            a = f.attrs
            a["format"] = FORMAT
            a["format_version"] = FORMAT_VERSION
            a["pmpar_version"] = __version__
            a["step"] = np.int64(sim.step_index)
            a["dt"] = sim.dt
            # the time step may change during a run (Simulation.set_dt): the first one,
            # the one before t_k and where the current one began
            a["dt0"] = sim.dt0
            a["dt_prev"] = sim.dt_prev
            a["dt_base"] = np.array([sim._t_base, float(sim._k_base)])
            a["time"] = sim.time
            if sim._lam_ref is not None:  # run.dt_from = "body": where the step follows
                a["dt_body"] = np.array([sim._lam_ref, sim.dt_limit_body])
            a["n_particles"] = np.int64(sim.n_total)
            a["dim"] = np.int32(sim.lattice.dim)
            a["ranks"] = np.int32(sim.size)
            a["broken_bonds"] = np.int64(round(glob[0]))
            a["broken_energy"] = glob[1]
            a["boundary_work"] = glob[2]
            a["damping_work"] = glob[3]  # over the steps done (pmpar.damping)
            a["friction_work"] = glob[4]  # over the steps done (pmpar.friction)
            a["load_work"] = glob[5:]  # per [[load]] that does work, in deck order
            a["initial_energy"] = sim.e0 if sim.e0 is not None else np.nan
            a["peak_work"] = sim._ledger.peak_work
            for k, v in resume_point.items():
                a[f"output_{k}"] = np.int64(v)
            for k, v in _sections(sim.deck).items():
                a[f"deck_{k}"] = v
            for ld in sim.loads:  # identical on every rank (rigid bodies are replicated)
                a[f"load_{ld.name}"] = np.asarray(ld.state(), dtype=np.float64)
            gid = st.gid[:n]
            for name in TRAVEL:
                arr = getattr(st, name)[:n]
                ds = f.create_dataset(name, (sim.n_total,) + arr.shape[1:], dtype=arr.dtype)
                if int(np.prod(arr.shape[1:])) > 0:  # an (N, 0) array holds nothing
                    write_rows(ds, gid, arr)
    except (OSError, RuntimeError) as e:  # h5py raises either on a full disk
        err = f"checkpoint: cannot write {tmp}: {str(e).splitlines()[0] if str(e) else e!r}"
    errs = comm.allgather(err)
    first = next((e for e in errs if e), None)
    if first:
        if comm.Get_rank() == 0 and tmp.exists():
            tmp.unlink()
        raise OutputError(first + " (the previous checkpoint is untouched)")
    comm.Barrier()
    if comm.Get_rank() == 0:
        os.replace(tmp, path)
    comm.Barrier()


def read(sim, path: Path) -> dict:
    """Load a checkpoint into ``sim`` (collective). Returns the output resume point."""
    comm = sim.comm
    path = Path(path)
    problem = None
    if comm.Get_rank() == 0:
        problem = _check(sim, path)
    problem = comm.bcast(problem, root=0)
    if problem:
        raise RestartError(problem)
    r, p = comm.Get_rank(), comm.Get_size()
    n = sim.n_total
    lo, hi = (n * r) // p, (n * (r + 1)) // p
    with h5py.File(path, "r", driver="mpio", comm=comm) as f:
        arrays = {}
        for name in TRAVEL:
            ds = f[name]
            if ds.size == 0:
                arrays[name] = np.zeros((hi - lo,) + ds.shape[1:], dtype=ds.dtype)
                continue
            with ds.collective:
                arrays[name] = np.ascontiguousarray(ds[lo:hi])
        a = dict(f.attrs)
    for ld in sim.loads:
        ld.set_state(a.get(f"load_{ld.name}", np.zeros(0)))
    st = sim.store
    st.set_owned(arrays)
    sim.step_index = int(a["step"])
    if "dt_base" in a:  # the step may have changed during the run (Simulation.set_dt)
        sim.dt, sim.dt_prev = float(a["dt"]), float(a["dt_prev"])
        sim._t_base, sim._k_base = float(a["dt_base"][0]), int(a["dt_base"][1])
        sim.time = float(a["time"])
        if "dt_body" in a and sim._lam_ref is not None:
            sim._lam_ref, sim.dt_limit_body = (float(v) for v in a["dt_body"])
        if sim.deck.run.steps is None:  # the steps to t_end at the current step
            sim.n_steps = sim.steps_to_end()
    else:
        sim.time = sim.step_index * sim.dt
    root = r == 0
    sim.broken_local = int(a["broken_bonds"]) if root else 0
    sim.e_broken_local = float(a["broken_energy"]) if root else 0.0
    sim.w_bc_local = float(a["boundary_work"]) if root else 0.0
    sim.w_damp_local = float(a["damping_work"]) if root else 0.0
    sim.w_fric_local = float(a.get("friction_work", 0.0)) if root else 0.0  # (format 4: none)
    for ld, w in zip(sim.forcing, np.atleast_1d(a["load_work"]), strict=True):
        ld.work_local = float(w) if root else 0.0
    e0 = float(a["initial_energy"])
    sim.e0 = None if np.isnan(e0) else e0
    sim._ledger.peak_work = float(a["peak_work"])
    sim._need_rebuild = True
    sim._refresh_ok = False  # new rows: a rebuild, not a refresh of the old ones
    sim._slot_cls = None  # and a new bond plan (the kept one is for the old rows)
    return {
        "frames": int(a["output_frames"]),
        "observations": int(a["output_observations"]),
        "broken_rows": int(a["output_broken_rows"]),
    }


def _check(sim, path: Path) -> str | None:
    """Rank 0: is ``path`` a checkpoint of this deck? ``None`` if so, else the problem."""
    if not path.exists():
        return f"restart: {path} not found"
    try:
        f = h5py.File(path, "r")
    except OSError:
        return f"restart: {path} is not an HDF5 file"
    with f:
        a = f.attrs
        if a.get("format") != FORMAT:
            return f"restart: {path} is not a pmpar checkpoint"
        if int(a.get("format_version", -1)) not in READS:
            return (
                f"restart: {path} has checkpoint format {a.get('format_version')}; "
                f"pmpar {__version__} reads formats {', '.join(map(str, READS))} only (rerun "
                "the case, or continue it with the pmpar that wrote it)"
            )
        mine = _sections(sim.deck)
        for k in PHYSICS:
            if a.get(f"deck_{k}") != mine[k]:
                return (
                    f"restart: the deck's [{k}] differs from the one that wrote {path}; "
                    f"only [run], [output], [[probe]] and [[monitor]] may change on restart"
                )
        if int(a["n_particles"]) != sim.n_total:
            return (
                f"restart: {path} holds {int(a['n_particles'])} particles, the deck {sim.n_total}"
            )
        if float(a.get("dt0", a["dt"])) != sim.dt0:
            return (
                f"run.dt: the checkpoint's run started with dt = "
                f"{float(a.get('dt0', a['dt'])):.17g} s, this deck gives {sim.dt0:.17g} s; a "
                "bitwise continuation needs the same dt"
            )
        missing = [k for k in TRAVEL if k not in f]
        if missing:
            return f"restart: {path} lacks {', '.join(missing)}"
    return None
