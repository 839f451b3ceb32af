"""Collective H5MD writer: ``OUTDIR/particles.h5``.

All ranks write their own rows at once (``driver="mpio"``, collective
transfers); nothing is gathered to rank 0. Rows are global ids, so a file is
the same whatever the number of ranks (see :mod:`pmpar.io.parallel`).

Layout (H5MD 1.1; documented in docs/output.md)::

    /h5md                               version = [1, 1], author/, creator/
    /particles/all/box                  dimension, boundary; edges [m]
    /particles/all/id, mass, species    static, [N]; species names in an attribute
    /particles/all/position/{step,time,value}          value [T][N][D] [m]
    /particles/all/velocity/{step,time,value}          [T][N][D] [m/s], whole-step v_k
    /particles/all/fracture_density/{step,time,value}  [T][N], Eq. 20
    /observables/<name>/{step,time,value}              thermo time series
    /connectivity/broken_bonds          [M][4+D]: id_i, id_j, step, time, midpoint
    /parameters                         deck text, version, ranks, dt, law constants

Every frame is flushed to disk before the run goes on, with the broken bonds
so far; thermo rows are kept in memory and written in batches (with the
broken bonds): whenever :data:`OBS_BATCH` rows are waiting, with a frame once
the last batch is :data:`OBS_SECONDS` old, with every checkpoint and at the
end (each small write costs about 0.15 ms under MPI-IO). A run killed, or
stopped by an error, between two writes loses the rows since the last one
in the file (they are on its standard output) and the breaks since then.
Series written at the same steps share one ``step`` and one ``time`` dataset
(hard links, as H5MD allows): the thermo series, and the frames' fields with
the fragment series.
"""

from __future__ import annotations

import functools
import os
import socket
import time
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..comm import fragments
from ..deck import LAWS
from ..errors import OutputError, RunError
from ..kernels import break_events
from .parallel import append_table, write_rows
from .reader import WRITING
from .series import OBSERVABLES, UNITS
from .xdmf import write_text_atomic, xdmf_text


def _io(method):
    """HDF5 failures while writing (h5py raises OSError or RuntimeError) -> one line."""

    @functools.wraps(method)
    def wrapper(self, *args, **kw):
        try:
            return method(self, *args, **kw)
        except (OSError, RuntimeError) as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise OutputError(f"output: writing {self.path} failed: {msg}") from None

    return wrapper


#: thermo rows kept before they are written (see the module docstring)
OBS_BATCH = 64

#: the kept thermo rows are written with a frame once the last rows written are this old [s]
OBS_SECONDS = 30.0

#: fragment statistics, written with every frame (the frames' step and time)
FRAGMENT_SERIES = (
    ("fragments", (), "1"),
    ("largest_fragment_mass", (), "kg"),
    ("fragment_masses", (32,), "1"),
)


def check_outdir(comm, outdir: Path, overwrite: bool, append: bool) -> Path:
    """Rank 0 checks the output directory, every rank gets the same verdict."""
    path = outdir / "particles.h5"
    problem = None
    if comm.Get_rank() == 0:
        try:
            if append:
                if not path.exists():
                    problem = f"restart: {path} does not exist (the run to continue writes there)"
            elif path.exists() and not overwrite:
                problem = (
                    f"output: {path} exists; pass --overwrite to replace it "
                    f"or -o to write elsewhere"
                )
            else:
                outdir.mkdir(parents=True, exist_ok=True)
                if not os.access(outdir, os.W_OK):
                    problem = f"output: directory {outdir} is not writable"
        except OSError as e:
            problem = f"output: cannot create {outdir}: {e.strerror}"
    problem = comm.bcast(problem, root=0)
    if problem:
        raise RunError(problem)
    if not h5py.get_config().mpi:
        raise RunError("output: h5py was built without MPI; run 'make env' (see README)")
    return path


class H5MDWriter:
    """Writes frames, observables and broken bonds of ``sim`` into ``outdir``.

    Parameters
    ----------
    sim : pmpar.sim.Simulation
    outdir : Path
    overwrite : bool
        Replace an existing ``particles.h5``.
    resume : dict or None
        From a checkpoint: ``{"frames", "observations", "broken_rows"}`` to keep;
        the file is opened for appending and anything written after the
        checkpoint is cut off.
    """

    def __init__(self, sim, outdir, overwrite: bool = False, resume: dict | None = None):
        self.comm = comm = sim.comm
        self.outdir = Path(outdir)
        self.path = check_outdir(comm, self.outdir, overwrite, append=resume is not None)
        self.n = sim.n_total
        self.dim = sim.lattice.dim
        self.fields = sim.deck.output.fields
        self.series = list(OBSERVABLES) + [o[0] for o in sim.extra_observables]
        self._extra = {name: (tuple(shape), unit) for name, shape, unit in sim.extra_observables}
        self._events: list[np.ndarray] = []
        self._rows: list[dict] = []  # thermo rows not yet written (observe)
        self._rows_written = time.monotonic()  # when flush_rows last wrote (rank 0's is used)
        #: open dataset handles by path (a lookup by path costs about 0.1 ms; a batch of
        #: thermo rows touches three datasets per series: they were 15 % of a 2D wall's loop)
        self._handles: dict = {}
        try:
            self.f = h5py.File(self.path, "r+" if resume else "w", driver="mpio", comm=comm)
        except OSError as e:
            raise RunError(f"output: cannot open {self.path}: {e}") from None
        if resume:
            self._truncate(resume)
        else:
            self._setup(sim)
        self.xmf_path = self.outdir / "particles.xmf"
        if self.fields:
            g = self.f["particles/all"][self.fields[0]]
            self._steps = [int(v) for v in g["step"][()]]
            self._times = [float(v) for v in g["time"][()]]
        sim.on_thermo = self.observe
        sim.on_break = self.record_breaks
        self._mark_writing()

    # ------------------------------------------------------------------
    def _series(self, parent, name, shape_tail=(), chunk_tail=None, dtype=np.float64, clock=None):
        """An H5MD time series ``parent/name/{step,time,value}``.

        With ``clock`` (a series' group) its ``step`` and ``time`` are hard links
        to that series' (H5MD 1.1 allows it): series written at the same steps
        share one pair, so a batch resizes and writes two datasets for them
        instead of two per series (each costs about 0.15 ms under MPI-IO).
        """
        g = parent.create_group(name)
        if clock is not None:
            g["step"], g["time"] = clock["step"], clock["time"]
        else:
            g.create_dataset("step", (0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
            g.create_dataset("time", (0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
            g["time"].attrs["unit"] = "s"
        chunks = (1,) + tuple(chunk_tail) if chunk_tail is not None else (256,) + shape_tail
        # per-particle frames: every row is written right after the resize, so HDF5
        # need not zero-fill new chunks first (which doubles the bytes written;
        # scaling/README.md)
        fill = {"fill_time": "never"} if chunk_tail is not None else {}
        g.create_dataset(
            "value",
            (0,) + shape_tail,
            maxshape=(None,) + shape_tail,
            dtype=dtype,
            chunks=chunks,
            **fill,
        )
        return g

    def _setup(self, sim):
        f, n, d = self.f, self.n, self.dim
        h = f.create_group("h5md")
        h.attrs["version"] = np.array([1, 1], dtype=np.int32)
        h.create_group("author").attrs["name"] = os.environ.get("USER", "pmpar user")
        c = h.create_group("creator")
        c.attrs["name"] = "pmpar"
        c.attrs["version"] = __version__
        part = f.create_group("particles/all")
        box = part.create_group("box")
        box.attrs["dimension"] = np.int32(d)
        # H5MD: "periodic" along lattice.periodic; positions are written unwrapped
        # (a particle that crosses the period keeps moving on, no image count)
        bnd = ["periodic" if a in sim.lattice.periodic else "none" for a in range(d)]
        box.attrs["boundary"] = np.array(bnd, dtype=h5py.string_dtype())
        box.create_dataset("edges", data=np.asarray(sim.lattice.size, dtype=np.float64))
        box.attrs["pmpar_origin"] = np.asarray(sim.lattice.origin, dtype=np.float64)
        chunk = max(1, min(n, 65536))
        tails = {"position": (d,), "velocity": (d,), "fracture_density": (), "fragment": ()}
        units = {"position": "m", "velocity": "m s-1", "fracture_density": "1", "fragment": "1"}
        frames = None  # the frames' step and time, shared by every field (and fragment series)
        for name in self.fields:
            dt = np.int64 if name == "fragment" else np.float64
            g = self._series(part, name, (n,) + tails[name], (chunk,) + tails[name], dt, frames)
            g["value"].attrs["unit"] = units[name]
            if frames is None:
                frames = g
        if "fragment" in self.fields:
            part["fragment/value"].attrs["meaning"] = (
                "label of the particle's fragment (connected over intact bonds): "
                "the smallest particle id in it"
            )
            obs0 = f.require_group("observables")
            for name, shape, unit in FRAGMENT_SERIES:
                self._series(obs0, name, shape, clock=frames)["value"].attrs["unit"] = unit
        for name, dt in (("id", np.int64), ("mass", np.float64), ("species", np.int32)):
            part.create_dataset(name, (n,), dtype=dt)
        part["mass"].attrs["unit"] = "kg"
        part["species"].attrs["names"] = np.array(
            [m.name for m in sim.deck.materials], dtype=h5py.string_dtype()
        )
        obs = f.require_group("observables")
        rows = None  # the thermo rows' step and time, shared by every thermo series
        for name in OBSERVABLES:
            g = self._series(obs, name, clock=rows)
            g["value"].attrs["unit"] = UNITS[name]
            if rows is None:
                rows = g
        for name, shape, unit in sim.extra_observables:
            self._series(obs, name, tuple(shape), clock=rows)["value"].attrs["unit"] = unit
        con = f.create_group("connectivity")
        bb = con.create_dataset(
            "broken_bonds",
            (0, 4 + d),
            maxshape=(None, 4 + d),
            dtype=np.float64,
            chunks=(4096, 4 + d),
        )
        bb.attrs["columns"] = np.array(
            ["id_i", "id_j", "step", "time", "x", "y", "z"][: 4 + d], dtype=h5py.string_dtype()
        )
        bb.attrs["position"] = "bond midpoint at the step it broke [m]"
        p = f.create_group("parameters")
        p.attrs["deck"] = sim.deck.source
        p.attrs["overrides"] = np.array(list(sim.deck.sets) or [""], dtype=h5py.string_dtype())
        p.attrs["deck_effective"] = sim.deck.effective_json()
        p.attrs["pmpar_version"] = __version__
        p.attrs["ranks"] = np.int32(sim.size)
        p.attrs["dt"] = sim.dt
        p.attrs["dt_limit"] = sim.dt_limit
        p.attrs["n_particles"] = np.int64(n)
        for law in sim.laws:
            g = p.create_group(f"material/{law.name}")
            for k in ("r0", "S0", "E", "G", "H", "p", "q", "r_p", "r_t", "r_c", "r_d"):
                g.attrs[k] = float(getattr(law, k))
            for k in ("r_p", "r_t", "r_c", "r_d"):  # the deck gives these in units of r0
                g.attrs[f"{k}_over_r0"] = float(getattr(law, k)) / law.r0
            g.attrs["tensile_strength"] = float(law.tensile_strength)
            g.attrs["law"] = LAWS[law.kind]  # (it said "lj" for the softening law)
            g.attrs["mass"] = float(sim.mass_of_mat[law.index])
        st = sim.store
        k = st.n_owned
        gid = st.gid[:k]
        write_rows(part["id"], gid, gid)
        write_rows(part["mass"], gid, sim.mass_of_mat[st.mat[:k]])
        write_rows(part["species"], gid, st.mat[:k])
        f.flush()

    def _truncate(self, resume: dict) -> None:
        """Cut every series to the checkpoint (collective): what the run wrote after it goes.

        The fields and series this run writes are set to the checkpoint's counts;
        any other series of the file (a field or probe the restarted deck leaves
        out) is cut to them too where it is longer, so that nothing it wrote
        after the checkpoint is paired with this run's steps (with the shared
        step and time) or left beyond them (a pair of its own, as in files of
        earlier versions).
        """
        part = self.f["particles/all"]
        for name in self.fields:
            if name not in part:
                raise RunError(f"restart: {self.path} has no field {name!r} to append to")
        obs = self.f["observables"]
        frames, m = resume["frames"], resume["observations"]
        framed = {name for name, _, _ in FRAGMENT_SERIES}
        mine = {f"particles/all/{name}" for name in self.fields}
        mine |= {f"observables/{name}" for name in self.series}
        if "fragment" in self.fields:
            mine |= {f"observables/{name}" for name in framed}
        for top, g_all in (("particles/all", part), ("observables", obs)):
            for name, g in g_all.items():
                if not (isinstance(g, h5py.Group) and "step" in g and "value" in g):
                    continue
                n = frames if top == "particles/all" or name in framed else m
                for k in ("step", "time", "value"):
                    if f"{top}/{name}" in mine or g[k].shape[0] > n:
                        g[k].resize(n, axis=0)
        for name in self.series:  # (after the cut: a new series takes the rows' clock)
            if name not in obs:
                self._add_series_on_resume(name, m)
        self.f["connectivity/broken_bonds"].resize(resume["broken_rows"], axis=0)
        self.f["parameters"].attrs["ranks_restarted"] = np.int32(self.comm.Get_size())
        self.f.flush()

    def _add_series_on_resume(self, name: str, m: int) -> None:
        """A series this version records that the file, written by an older one, lacks.

        Created with the file's first ``m`` thermo steps and times and NaN values
        (not recorded then), so that the appended rows line up (collective).
        """
        obs = self.f["observables"]
        shape, unit = self._extra.get(name, ((), UNITS.get(name, "")))
        ref = obs[OBSERVABLES[0]]  # (cut to m rows by _truncate: the thermo rows' clock)
        g = self._series(obs, name, shape, clock=ref)
        g["value"].attrs["unit"] = unit
        g["value"].resize(m, axis=0)
        if self.comm.Get_rank() == 0 and m:
            g["value"][:] = np.full((m,) + shape, np.nan)

    def _ds(self, path: str):
        """The dataset at ``path`` in the file, its handle kept while the file is open."""
        h = self._handles.get(path)
        if h is None:
            h = self._handles[path] = self.f[path]
        return h

    def _series_ds(self, group: str) -> dict:
        """The ``step``, ``time`` and ``value`` datasets of an H5MD time series."""
        return {k: self._ds(f"{group}/{k}") for k in ("step", "time", "value")}

    def _targets(self, groups: list[str]) -> tuple[list, list]:
        """The datasets of the series ``groups``, each once: ``(values, clocks)``.

        Lists of ``(dataset, column)``: a series' ``value`` with the series' name,
        then the ``step`` and ``time`` with ``"step"`` and ``"time"`` (the keys
        of a thermo row alike). A ``step`` or ``time`` that series share (hard
        links, :meth:`_series`; a file of an older version has one per series)
        is listed once: a batch resizes and writes it once. Callers write the
        values first, then the clocks, so a frame or batch cut short by an
        error is one the readers do not count (they take the shortest of the
        three).
        """
        out = self._handles.get(tuple(groups))  # (kept with the handles: listing a 2D
        if out is not None:  # wall's 26 series took 0.6 ms, at every frame)
            return out
        values, clocks, seen = [], [], set()
        for group in groups:
            for key, ds in self._series_ds(group).items():
                if ds.id not in seen:
                    seen.add(ds.id)
                    if key == "value":
                        values.append((ds, group.rsplit("/", 1)[1]))
                    else:
                        clocks.append((ds, key))
        out = self._handles[tuple(groups)] = (values, clocks)
        return out

    @property
    def n_frames(self) -> int:
        if not self.fields:
            return 0
        return int(self._ds(f"particles/all/{self.fields[0]}/step").shape[0])

    @property
    def n_observations(self) -> int:
        return int(self._ds("observables/total/step").shape[0])

    @property
    def n_broken_rows(self) -> int:
        return int(self._ds("connectivity/broken_bonds").shape[0])

    # ------------------------------------------------------------------
    @_io
    def frame(self, sim) -> None:
        """Append one frame of every field and the broken bonds so far (collective).

        The kept thermo rows go with it once the last of them written is
        :data:`OBS_SECONDS` old (rank 0's clock, so that every rank agrees).
        """
        if self._rows and self.comm.bcast(
            time.monotonic() - self._rows_written >= OBS_SECONDS, root=0
        ):
            self.flush_rows(flush=False)
        self.flush_breaks()
        st = sim.store
        k = st.n_owned
        gid = st.gid[:k]
        labels = fragments.labels(sim) if "fragment" in self.fields else None
        data = {
            "position": lambda: st.x[:k],
            "velocity": sim.whole_step_velocity,
            "fracture_density": st.fracture_density,
            "fragment": lambda: labels,
        }
        t = self.n_frames
        groups = [f"particles/all/{name}" for name in self.fields]
        if labels is not None:
            stats = fragments.statistics(sim, labels)
            groups += [f"observables/{name}" for name, _, _ in FRAGMENT_SERIES]
        clock = {"step": sim.step_index, "time": sim.time}
        for part in self._targets(groups):  # every value, then the (shared) step and time
            for ds, _ in part:
                ds.resize(t + 1, axis=0)
            for ds, col in part:
                if col in data:  # a field (collective)
                    write_rows(ds, gid, data[col](), frame=t)
                elif self.comm.Get_rank() == 0:
                    ds[t] = clock[col] if col in clock else stats[col]
        self.f.flush()
        self._steps.append(sim.step_index)
        self._times.append(sim.time)
        self._write_xmf()

    def _write_xmf(self) -> None:
        """Rank 0 rewrites the XDMF sidecar for the frames on disk (atomic replace)."""
        if self.comm.Get_rank() != 0 or "position" not in self.fields:
            return
        text = xdmf_text(
            self.n, self.dim, self._times, self._steps, self.fields, h5_name=self.path.name
        )
        write_text_atomic(self.xmf_path, text)

    def observe(self, row: dict) -> None:
        """Keep one thermo row for ``/observables`` (written by :meth:`flush_rows`)."""
        keep = ("step", "time", *self.series)
        self._rows.append({k: np.copy(row[k]) if isinstance(row[k], np.ndarray) else row[k]
                           for k in keep})  # fmt: skip
        if len(self._rows) >= OBS_BATCH:
            self.flush_rows()

    @_io
    def flush_rows(self, flush: bool = True) -> None:
        """Append the kept thermo rows to ``/observables`` (collective resize, rank 0 writes).

        ``flush=False``: leave the file's flush to the caller (a frame's).
        """
        self.flush_breaks()  # (collective: the broken bonds so far, with every batch)
        rows, self._rows = self._rows, []
        if not rows:
            return
        t = self.n_observations
        m = len(rows)
        for part in self._targets([f"observables/{name}" for name in self.series]):
            for ds, _ in part:  # the values, then their step and time (_targets)
                ds.resize(t + m, axis=0)
            if self.comm.Get_rank() == 0:
                for ds, col in part:
                    ds[t:] = np.array([r[col] for r in rows], dtype=ds.dtype)
        self._rows_written = time.monotonic()
        if flush:
            self.f.flush()

    def record_breaks(self, sim, where) -> None:
        """Keep this step's broken bonds (counted at their smaller-id endpoint)."""
        rows, slots = where
        st = sim.store
        ev = np.empty((len(rows), 4 + self.dim))
        m = break_events(st.gid, st.x, st.nbr, rows, slots, float(sim.step_index), sim.time, ev)
        if m:
            self._events.append(ev[:m])

    @_io
    def flush_breaks(self) -> None:
        """Append the buffered broken bonds of all ranks (collective)."""
        ev = np.concatenate(self._events) if self._events else np.zeros((0, 4 + self.dim))
        self._events = []
        append_table(self._ds("connectivity/broken_bonds"), ev, self.comm)

    @_io
    def resume_point(self) -> dict:
        """What a checkpoint taken now must remember of this file (flushes rows and breaks)."""
        self.flush_rows()
        self.flush_breaks()
        self.f.flush()
        return {
            "frames": self.n_frames,
            "observations": self.n_observations,
            "broken_rows": self.n_broken_rows,
        }

    @_io
    def _mark_writing(self) -> None:
        """Say in the file who writes it, until :meth:`close` (collective).

        ``pmpar export`` and ``animate`` refuse a file whose writer is alive
        (:attr:`pmpar.io.reader.Run.writing`); a run that died leaves the mark
        with a process that no longer exists.
        """
        me = f"{socket.gethostname()}:{os.getpid()}" if self.comm.Get_rank() == 0 else None
        self.f.attrs[WRITING] = self.comm.bcast(me, root=0)
        self.f.flush()

    @_io
    def close(self) -> None:
        if self.f:
            self.flush_rows()
            self.flush_breaks()
            if WRITING in self.f.attrs:
                del self.f.attrs[WRITING]
            self._handles = {}
            self.f.close()
            self.f = None
