"""Collective H5MD writer: ``OUTDIR/particles.h5``.

All ranks write their own rows at once (``driver="mpio"``, collective
transfers); nothing is gathered to rank 0. Rows are global ids, so a file is
the same whatever the number of ranks. Each rank's owned ids are sorted, so
its rows form a few contiguous runs, selected together as one hyperslab
union and written in one collective call per field.

Layout (H5MD 1.1)::

    /h5md                        version = [1, 1], author/, creator/
    /particles/all/box           dimension, boundary; edges
    /particles/all/id, mass, species          (static, [N])
    /particles/all/position/{step,time,value}  value [T][N][D]
    /particles/all/velocity/{step,time,value}  half-step velocity v_{k-1/2} (v_0 at k = 0)
    /particles/all/fracture_density/{step,time,value}  [T][N], Eq. 20
    /observables/<name>/{step,time,value}      thermo time series
    /parameters                  deck text, version, ranks, dt, law constants
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from .. import __version__
from ..errors import RunError

OBSERVABLES = ("kinetic", "potential", "total", "broken_energy", "broken_bonds")


def open_writer(sim, outdir, overwrite: bool = False, deck_text: str = ""):
    return H5MDWriter(sim, Path(outdir), overwrite, deck_text)


class H5MDWriter:
    def __init__(self, sim, outdir: Path, overwrite: bool, deck_text: str):
        comm = sim.comm
        self.comm = comm
        self.path = outdir / "particles.h5"
        problem = None
        if comm.Get_rank() == 0:
            try:
                if self.path.exists() and not overwrite:
                    problem = (
                        f"output: {self.path} exists; pass --overwrite to replace it "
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
        try:
            self.f = h5py.File(self.path, "w", driver="mpio", comm=comm)
        except OSError as e:
            raise RunError(f"output: cannot create {self.path}: {e}") from None
        self.n = sim.n_total
        self.dim = sim.lattice.dim
        self.n_frames = 0
        self.n_obs = 0
        self._setup(sim, deck_text)
        sim.on_thermo = self.observe

    # ------------------------------------------------------------------
    def _setup(self, sim, deck_text):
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
        box.attrs["boundary"] = np.array(["none"] * d, dtype=h5py.string_dtype())
        box.create_dataset("edges", data=np.asarray(sim.lattice.size, dtype=np.float64))
        chunk = max(1, min(n, 65536))
        self.ds = {}
        for name, tail in (("position", (d,)), ("velocity", (d,)), ("fracture_density", ())):
            g = part.create_group(name)
            g.create_dataset("step", (0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
            g.create_dataset("time", (0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
            g.create_dataset(
                "value",
                (0, n) + tail,
                maxshape=(None, n) + tail,
                dtype=np.float64,
                chunks=(1, chunk) + tail,
            )
            self.ds[name] = g
        for name, dt in (("id", np.int64), ("mass", np.float64), ("species", np.int32)):
            self.ds[name] = part.create_dataset(name, (n,), dtype=dt)
        self.ds["species"].attrs["names"] = np.array(
            [m.name for m in sim.deck.materials], dtype=h5py.string_dtype()
        )
        obs = f.create_group("observables")
        for name in OBSERVABLES:
            g = obs.create_group(name)
            g.create_dataset("step", (0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
            g.create_dataset("time", (0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
            g.create_dataset("value", (0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
        p = f.create_group("parameters")
        p.attrs["deck"] = deck_text
        p.attrs["pmpar_version"] = __version__
        p.attrs["ranks"] = np.int32(sim.size)
        p.attrs["dt"] = sim.dt
        p.attrs["dt_limit"] = sim.dt_limit
        for law in sim.laws:
            g = p.create_group(f"material/{law.name}")
            for k in ("r0", "S0", "E", "G", "H", "p", "q", "r_t", "r_c", "r_d", "tensile_strength"):
                g.attrs[k] = float(getattr(law, k))
            g.attrs["law"] = "linear" if law.kind == 0 else "lj"
        st = sim.store
        nown = st.n_owned
        self._write_rows(self.ds["id"], None, st.gid[:nown], st.gid[:nown])
        self._write_rows(self.ds["mass"], None, st.gid[:nown], sim.mass_of_mat[st.mat[:nown]])
        self._write_rows(self.ds["species"], None, st.gid[:nown], st.mat[:nown])
        self.f.flush()

    def _write_rows(self, dset, frame, gid, data):
        """Collectively write ``data`` into rows ``gid`` (sorted) of ``dset`` (at ``frame``)."""
        data = np.ascontiguousarray(data, dtype=dset.dtype)
        fspace = dset.id.get_space()
        fspace.select_none()
        shape = dset.shape
        lead = () if frame is None else (frame,)
        tail = shape[len(lead) + 1 :]
        if len(gid):
            brk = np.nonzero(np.diff(gid) != 1)[0] + 1
            starts = np.concatenate([[0], brk])
            ends = np.concatenate([brk, [len(gid)]])
            for a, b in zip(starts, ends, strict=True):
                start = lead + (int(gid[a]),) + (0,) * len(tail)
                count = (1,) * len(lead) + (int(b - a),) + tuple(tail)
                fspace.select_hyperslab(start, count, op=h5py.h5s.SELECT_OR)
        mshape = (max(len(gid), 1),) + tuple(tail)
        mspace = h5py.h5s.create_simple(mshape)
        if not len(gid):
            mspace.select_none()
            data = np.zeros(mshape, dtype=dset.dtype)
        dxpl = h5py.h5p.create(h5py.h5p.DATASET_XFER)
        dxpl.set_dxpl_mpio(h5py.h5fd.MPIO_COLLECTIVE)
        dset.id.write(mspace, fspace, data, dxpl=dxpl)

    def frame(self, sim) -> None:
        """Append one frame of every field (collective)."""
        st = sim.store
        n = st.n_owned
        t = self.n_frames
        gid = st.gid[:n]
        fields = {"position": st.x[:n], "velocity": st.v, "fracture_density": st.fracture_density()}
        for name, data in fields.items():
            g = self.ds[name]
            g["value"].resize(t + 1, axis=0)
            g["step"].resize(t + 1, axis=0)
            g["time"].resize(t + 1, axis=0)
            self._write_rows(g["value"], t, gid, data)
            if self.comm.Get_rank() == 0:
                g["step"][t] = sim.step_index
                g["time"][t] = sim.step_index * sim.dt
        self.n_frames += 1
        self.f.flush()

    def observe(self, row: dict) -> None:
        """Append one thermo row to ``/observables`` (collective resize, rank 0 writes)."""
        t = self.n_obs
        for name in OBSERVABLES:
            g = self.f["observables"][name]
            for k in ("step", "time", "value"):
                g[k].resize(t + 1, axis=0)
            if self.comm.Get_rank() == 0:
                g["step"][t] = row["step"]
                g["time"][t] = row["time"]
                g["value"][t] = row[name]
        self.n_obs += 1

    def close(self) -> None:
        if self.f:
            self.f.close()
            self.f = None
