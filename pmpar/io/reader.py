"""Serial reader of a run's ``OUTDIR/particles.h5`` (no MPI needed).

The file is the H5MD 1.1 file written collectively by
:class:`pmpar.io.writer.H5MDWriter`; this module opens it with plain
``h5py.File(path, "r")`` so it works in any Python session, notebook or
post-processing script::

    from pmpar.io.reader import open_run

    with open_run("punch") as run:
        x = run.position(-1)                 # [N][D] m, last frame
        f = run.field("fracture_density")    # [N], 0..1
        t, k = run.series("kinetic")         # s, J
        bb = run.broken_bonds()              # sorted by (step, id_i, id_j)

Rows of every per-particle array are global particle ids, so ``x[i]`` is
particle ``i`` whatever the number of ranks that wrote the file. Frames are
read lazily, one at a time; the small static arrays (ids, masses, species)
are read when the file is opened.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from ..errors import RunError
from .series import OBSERVABLES

#: the thermo series every run writes, in the order the writer creates them
STANDARD_SERIES = OBSERVABLES

FILENAME = "particles.h5"
#: root attribute ``"host:pid"`` of the rank-0 process writing the file; removed at the end
WRITING = "pmpar_writing"


def _plain(value):
    """An HDF5 attribute value as a plain Python / numpy value.

    Numpy scalars become Python scalars, bytes become ``str``, string arrays
    become lists of ``str``; numeric arrays stay numpy arrays.
    """
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray) and value.dtype.kind in "OSU":
        return [_plain(v) if isinstance(v, bytes) else str(v) for v in value.tolist()]
    return value


def open_run(outdir) -> Run:
    """Open the results of a run for reading.

    Parameters
    ----------
    outdir : str or os.PathLike
        The run's output directory (the ``-o`` of ``pmpar run``), or the
        ``particles.h5`` file itself.

    Returns
    -------
    Run
        Open reader; use it as a context manager or call :meth:`Run.close`.

    Raises
    ------
    pmpar.errors.RunError
        The directory or its ``particles.h5`` does not exist, the file is not
        HDF5, or it is not a pmpar H5MD file. The message names the path.
    """
    return Run(outdir)


class Run:
    """The output of one ``pmpar run``, as numpy arrays.

    Parameters
    ----------
    outdir : str or os.PathLike
        Output directory, or the ``particles.h5`` file in it.

    Attributes
    ----------
    path : pathlib.Path
        The ``particles.h5`` file.
    outdir : pathlib.Path
        The directory that holds it.
    fields : tuple of str
        Per-particle fields written in each frame (a subset of
        ``position``, ``velocity``, ``fracture_density``; ``output.fields``).
    frames : int
        Number of frames.
    steps : ndarray of int64, shape (frames,)
        Time-step index of each frame.
    times : ndarray of float64, shape (frames,)
        Time of each frame [s].
    dim : int
        Space dimension, 2 or 3.
    n_particles : int
        Number of particles ``N``.
    ids : ndarray of int64, shape (N,)
        Global particle ids (row ``i`` holds particle ``i``).
    mass : ndarray of float64, shape (N,)
        Particle masses [kg].
    species : ndarray of int32, shape (N,)
        Material index of each particle into :attr:`species_names`.
    species_names : list of str
        Material names, in deck order.
    box : ndarray of float64, shape (dim,)
        Edges of the box the lattice fills [m] (origin at 0).
    parameters : dict
        Attributes of ``/parameters``: ``deck`` (text), ``deck_effective``
        (JSON), ``pmpar_version``, ``ranks``, ``dt`` [s], ``dt_limit`` [s],
        ``n_particles``, ``overrides``, ...
    materials : dict of str to dict
        Law constants per material name (``/parameters/material/<name>``):
        ``E`` [Pa], ``r0`` [m], ``S0`` [N/m], ``r_t``, ``r_c``, ``r_d`` (bond
        lengths [m]), ``mass`` [kg], ``law``, ...
    series_names : list of str
        Names of the time series in ``/observables``: the standard ones
        first (see :data:`STANDARD_SERIES`), then any others sorted.
    locked : bool
        The file is held open for writing with an HDF5 lock: it was opened
        without file locking, and only the frames flushed so far are seen.
    writer : str or None
        ``"host:pid"`` of the rank-0 process of the ``pmpar run`` that has the
        file open for writing (it is removed when the run closes the file),
        or ``None``. A run that died leaves it behind; :attr:`writing` tells.
    """

    def __init__(self, outdir):
        p = Path(outdir)
        if p.is_dir():
            path = p / FILENAME
        elif p.suffix in (".h5", ".hdf5") and p.exists():
            path = p
        elif p.exists():
            raise RunError(f"{p} is not a run output directory (nor an HDF5 file)")
        else:
            raise RunError(f"run output: directory {p} does not exist")
        if not path.is_file():
            raise RunError(
                f"run output: {path} does not exist (is {path.parent} the -o of a 'pmpar run'?)"
            )
        self.path = path
        self.outdir = path.parent
        self._f = None
        self._nbonds = None
        self.locked = False
        self._f = self._open(path)
        try:
            self._load()
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------
    def _open(self, path: Path) -> h5py.File:
        try:
            return h5py.File(path, "r")
        except OSError as e:
            msg = str(e)
            if "lock" in msg.lower():
                # a run still writing the file holds an HDF5 lock; reading what has been
                # flushed so far is allowed (the writer flushes after every frame)
                try:
                    f = h5py.File(path, "r", locking=False)
                    self.locked = True
                    return f
                except (OSError, TypeError, ValueError):
                    pass
            if not h5py.is_hdf5(path):
                raise RunError(f"run output: {path} is not an HDF5 file") from None
            raise RunError(f"run output: cannot open {path}: {msg}") from None

    def _load(self) -> None:
        f = self._f
        creator = f.get("h5md/creator")
        if creator is None or _plain(creator.attrs.get("name")) != "pmpar":
            raise RunError(f"run output: {self.path} is not a pmpar H5MD file (no /h5md/creator)")
        if "particles/all" not in f or "parameters" not in f:
            raise RunError(f"run output: {self.path} has no /particles/all or /parameters")
        part = f["particles/all"]
        self._part = part
        self.ids = part["id"][()]
        self.mass = part["mass"][()]
        self.species = part["species"][()]
        self.species_names = _plain(part["species"].attrs.get("names", np.array([], dtype="O")))
        self.box = part["box/edges"][()] if "box/edges" in part else None
        self.n_particles = int(self.ids.shape[0])
        self.dim = int(part["box"].attrs["dimension"]) if "box" in part else len(self.box)
        bnd = _plain(part["box"].attrs.get("boundary", [])) if "box" in part else []
        #: periodic axes (lattice.periodic; positions are unwrapped)
        self.periodic = tuple(a for a, b in enumerate(bnd) if b == "periodic")

        known = ("position", "velocity", "fracture_density")
        self.fields = tuple(n for n in known if n in part and "value" in part[n]) + tuple(
            sorted(
                n
                for n in part
                if n not in known and isinstance(part[n], h5py.Group) and "value" in part[n]
            )
        )
        # a run that stopped mid-frame may have fields a frame ahead of the step and time
        # (or, in files of earlier versions, of each other): keep complete frames
        lens = [
            min(part[n]["step"].shape[0], part[n]["time"].shape[0], part[n]["value"].shape[0])
            for n in self.fields
        ]
        self.frames = int(min(lens)) if lens else 0
        if self.fields:
            g = part[self.fields[0]]
            self.steps = g["step"][: self.frames].astype(np.int64)
            self.times = g["time"][: self.frames].astype(np.float64)
        else:
            self.steps = np.zeros(0, dtype=np.int64)
            self.times = np.zeros(0)

        self.writer = _plain(f.attrs.get(WRITING)) or None
        self.parameters = {k: _plain(v) for k, v in f["parameters"].attrs.items()}
        mats = f["parameters"].get("material")
        self.materials = {}
        if mats is not None:
            for name in mats:
                self.materials[name] = {k: _plain(v) for k, v in mats[name].attrs.items()}

        obs = f.get("observables")
        names = [n for n in obs if "value" in obs[n]] if obs is not None else []
        self._obs = obs
        self.series_names = [n for n in STANDARD_SERIES if n in names] + sorted(
            n for n in names if n not in STANDARD_SERIES
        )

    # ------------------------------------------------------------------
    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._f is None else f"{self.frames} frames"
        return (
            f"<pmpar Run {self.path}: {self.n_particles} particles, {self.dim}D, "
            f"fields {list(self.fields)}, {state}>"
        )

    def close(self) -> None:
        """Close the HDF5 file (arrays already returned stay valid)."""
        if self._f is not None:
            self._f.close()
            self._f = None

    def _file(self) -> h5py.File:
        if self._f is None:
            raise RunError(f"run output: {self.path} was closed")
        return self._f

    # ------------------------------------------------------------------
    @property
    def deck(self) -> dict:
        """The effective deck (defaults and ``--set`` applied), as a dict."""
        text = self.parameters.get("deck_effective")
        return json.loads(text) if text else {}

    @property
    def spacing(self) -> float:
        """Lattice spacing (nearest-neighbour distance) ``r0`` [m]."""
        lat = self.deck.get("lattice", {})
        if "spacing" in lat:
            return float(lat["spacing"])
        r0 = [m["r0"] for m in self.materials.values() if "r0" in m]
        if r0:
            return float(r0[0])
        raise RunError(f"run output: {self.path} records no lattice spacing")

    @property
    def origin(self) -> np.ndarray:
        """Lower corner of the lattice box [m] (``lattice.origin``; zeros by default)."""
        o = self.deck.get("lattice", {}).get("origin")
        return np.asarray(o if o is not None else [0.0] * self.dim, dtype=np.float64)

    @property
    def lattice_kind(self) -> str:
        """``"triangular"`` (2D) or ``"fcc"`` (3D)."""
        return self.deck.get("lattice", {}).get("kind", "triangular" if self.dim == 2 else "fcc")

    @property
    def writing(self) -> str | None:
        """Who still writes the file: ``"pid P on host H"``, or ``None`` if nobody.

        ``None`` for a finished run and for one whose writer died (its
        process is gone, on this host); a writer on another host cannot be
        checked and counts as writing.
        """
        import os
        import socket

        if self.locked and not self.writer:
            return "another process (the file is locked)"
        if not self.writer:
            return None
        host, _, pid = str(self.writer).rpartition(":")
        if host == socket.gethostname() and pid.isdigit():
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:
                return None  # the run died; its frames so far are whole
            except PermissionError:
                pass
        return f"pid {pid} on host {host}"

    @property
    def dt(self) -> float:
        """Time step [s]."""
        return float(self.parameters["dt"])

    def frame_index(self, frame: int) -> int:
        """A frame number (negative counts from the end) as an index in ``0..frames-1``.

        Raises
        ------
        pmpar.errors.RunError
            The run has no frame ``frame``.
        """
        k = int(frame)
        if not -self.frames <= k < self.frames:
            raise RunError(
                f"run output: {self.path} has no frame {frame} "
                f"({self.frames} frames: 0..{self.frames - 1}, or negative from the end)"
            )
        return k % self.frames

    def frame_at(self, time: float) -> int:
        """Index of the frame nearest to ``time`` [s]."""
        if not self.frames:
            raise RunError(f"run output: {self.path} has no frames")
        return int(np.argmin(np.abs(self.times - float(time))))

    def field(self, name: str, frame: int = -1) -> np.ndarray:
        """One frame of a per-particle field.

        Parameters
        ----------
        name : str
            ``"position"`` [m], ``"velocity"`` [m/s] (at the half step
            before the frame's step) or ``"fracture_density"`` [1] (broken
            over original bonds, 0..1).
        frame : int, optional
            Frame number, negative from the end (default: the last frame).

        Returns
        -------
        ndarray of float64
            Shape ``(N, D)`` for vectors, ``(N,)`` for scalars; row ``i`` is
            particle id ``i``.

        Raises
        ------
        pmpar.errors.RunError
            The field was not written (see :attr:`fields`) or no such frame.
        """
        if name not in self.fields:
            raise RunError(
                f"run output: {self.path} has no field {name!r} "
                f"(written: {', '.join(self.fields) or 'none'}; see output.fields)"
            )
        k = self.frame_index(frame)
        return self._file()["particles/all"][name]["value"][k]

    def position(self, frame: int = -1) -> np.ndarray:
        """Positions [m], shape ``(N, D)``, of one frame (default: last)."""
        return self.field("position", frame)

    def velocity(self, frame: int = -1) -> np.ndarray:
        """Velocities [m/s], shape ``(N, D)``, of one frame (default: last)."""
        return self.field("velocity", frame)

    def fracture_density(self, frame: int = -1) -> np.ndarray:
        """Fracture density [1], shape ``(N,)``, of one frame (default: last)."""
        return self.field("fracture_density", frame)

    # ------------------------------------------------------------------
    def series(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """A time series of ``/observables``.

        Parameters
        ----------
        name : str
            One of :attr:`series_names`, e.g. ``"kinetic"`` [J] or
            ``"broken_bonds"`` (cumulative count).

        Returns
        -------
        time : ndarray of float64, shape (T,)
            [s]
        value : ndarray
            Shape ``(T,)`` (or ``(T, ...)`` for vector observables), in the
            unit of :meth:`series_unit`.
        """
        g = self._group(name)
        n = min(g["time"].shape[0], g["value"].shape[0])
        return g["time"][:n].astype(np.float64), g["value"][:n]

    def series_steps(self, name: str) -> np.ndarray:
        """Time-step indices (int64, shape ``(T,)``) of a time series."""
        g = self._group(name)
        return g["step"][: min(g["step"].shape[0], g["value"].shape[0])].astype(np.int64)

    def series_unit(self, name: str) -> str:
        """Unit of a time series' values (``"J"``, ``"1"``, ...; ``""`` if unrecorded)."""
        return str(_plain(self._group(name)["value"].attrs.get("unit", "")))

    def _group(self, name: str) -> h5py.Group:
        self._file()
        if name not in self.series_names:
            raise RunError(
                f"run output: {self.path} has no series {name!r} "
                f"(has: {', '.join(self.series_names) or 'none'})"
            )
        return self._obs[name]

    # ------------------------------------------------------------------
    def broken_bonds(self, sort: bool = True) -> np.ndarray:
        """The broken-bond event log.

        Parameters
        ----------
        sort : bool, optional
            Sort by (step, id_i, id_j) (default). The file holds the rows of
            each flush in rank order, so the unsorted order depends on the
            number of ranks.

        Returns
        -------
        ndarray, structured, shape (M,)
            Fields ``id_i``, ``id_j`` (int64; ``id_i < id_j``), ``step``
            (int64), ``time`` [s] and ``x``, ``y`` (and ``z`` in 3D): the bond
            midpoint [m] at the step it broke. Index it like a dict, e.g.
            ``bb["id_i"]``; ``midpoints(bb)`` gives the ``(M, D)`` array.
        """
        f = self._file()
        axes = ("x", "y", "z")[: self.dim]
        dtype = np.dtype(
            [("id_i", np.int64), ("id_j", np.int64), ("step", np.int64), ("time", np.float64)]
            + [(a, np.float64) for a in axes]
        )
        d = f.get("connectivity/broken_bonds")
        if d is None:
            return np.zeros(0, dtype=dtype)
        raw = d[()]
        cols = _plain(d.attrs.get("columns", None))
        if cols is None:
            cols = ["id_i", "id_j", "step", "time", *axes]
        cols = list(cols)
        out = np.empty(raw.shape[0], dtype=dtype)
        for name in dtype.names:
            if name not in cols:
                raise RunError(f"run output: {self.path} broken_bonds has no column {name!r}")
            c = raw[:, cols.index(name)]
            out[name] = np.rint(c).astype(np.int64) if dtype[name].kind == "i" else c
        if sort:
            out = out[np.lexsort((out["id_j"], out["id_i"], out["step"]))]
        return out

    # ------------------------------------------------------------------
    def original_bonds(self) -> np.ndarray:
        """Number of bonds each particle had at t = 0 (int64, shape ``(N,)``).

        Every pair of lattice neighbours present at t = 0 is bonded; the pairs
        are found from the frame-0 positions (which are the lattice sites).

        Raises
        ------
        pmpar.errors.RunError
            No ``position`` field was written.
        """
        if self._nbonds is not None:
            return self._nbonds
        from ..lattice import Lattice

        lat = Lattice(
            self.lattice_kind, self.spacing, tuple(self.box), tuple(self.origin), 0.0,
            self.periodic,
        )  # fmt: skip
        x0 = self.position(0)
        if not len(x0):
            self._nbonds = np.zeros(0, dtype=np.int64)
            return self._nbonds
        ic = np.rint((x0 - np.asarray(self.origin)) / lat.unit).astype(np.int64)
        shift = ic.min(axis=0) - 3
        n = ic.max(axis=0) - shift + 4

        def key(c):
            c = lat.wrap(c) - shift  # periodic axes: the site across the period
            k = c[..., -1]
            for ax in range(self.dim - 2, -1, -1):
                k = k * n[ax] + c[..., ax]
            return k

        sites = np.sort(key(ic))
        near = key(ic[:, None, :] + lat.offsets[None, :, :])
        self._nbonds = np.isin(near, sites).sum(axis=1).astype(np.int64)
        return self._nbonds

    def broken_count(self, frame: int = -1) -> np.ndarray:
        """Broken bonds per particle (int64, shape ``(N,)``) in a frame, from the event log.

        A frame at step ``k`` is written after the bond forces of step ``k``,
        so it holds the bonds logged with a step ``<= k``.
        """
        k = self.frame_index(frame)
        bb = self.broken_bonds()
        b = bb[bb["step"] <= self.steps[k]]
        n = self.n_particles
        return np.bincount(b["id_i"], minlength=n) + np.bincount(b["id_j"], minlength=n)

    def fracture_density_from_log(self, frame: int = -1) -> np.ndarray:
        """Fracture density [1], shape ``(N,)``, rebuilt from the broken-bond log.

        Broken over original bonds (Eq. 20), equal to the ``fracture_density``
        field of the frame; for runs whose ``output.fields`` left it out (needs
        ``position``).
        """
        nb = self.original_bonds()
        return self.broken_count(frame) / np.maximum(nb, 1)


def midpoints(bonds: np.ndarray) -> np.ndarray:
    """Midpoints [m], shape ``(M, D)``, of a :meth:`Run.broken_bonds` array."""
    axes = [a for a in ("x", "y", "z") if a in bonds.dtype.names]
    return np.stack([bonds[a] for a in axes], axis=-1) if len(bonds) else np.zeros((0, len(axes)))
