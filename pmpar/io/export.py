"""``pmpar export OUTDIR``: a run's frames as a trajectory OVITO opens (serial, no MPI).

Two formats, both streamed one frame at a time from ``particles.h5`` (memory:
one frame of one field at a time, whatever the number of frames):

``gsd``
    HOOMD-blue's GSD (``OUTDIR/particles.gsd``), written with the ``gsd``
    package. Per frame: ``configuration/step``, ``configuration/box`` (the
    lattice box ``[Lx, Ly, Lz, 0, 0, 0]``; ``Lz = 0`` in 2D) and
    ``configuration/dimensions``; ``particles/position`` [m] (float32, as the
    schema has it) **relative to the centre of the lattice box**, because
    HOOMD boxes are centred on the origin (the shift is in
    ``log/pmpar/box_origin``: add it back for lattice coordinates);
    ``particles/types`` (material names) and ``particles/typeid``;
    ``particles/mass`` [kg]; ``particles/velocity`` [m/s]; the other
    per-particle fields as ``log/particles/<name>`` (``fracture_density``,
    ``fragment``, and ``id``); the frame time [s] as ``log/pmpar/time``.
    OVITO shows the ``log/particles/*`` arrays as particle properties of the
    same name and ``log/pmpar/time`` as the global attribute ``pmpar/time``.
``extxyz``
    Extended XYZ (``OUTDIR/particles.xyz``), text. Per frame: the particle
    count, then a comment line with ``Lattice`` (the box vectors; in 2D the
    third is ``(0, 0, spacing)``), ``Origin`` (the lattice origin),
    ``pbc="F F F"``, ``Time`` [s], ``Step`` and ``Properties``, then one line
    per particle in id order: ``species:S:1`` (material name), ``id:I:1``,
    ``pos:R:3`` [m] (absolute coordinates, ``z = 0`` in 2D), ``mass:R:1``
    [kg], ``velo:R:3`` [m/s], ``fracture_density:R:1``, ``fragment:I:1``.
    OVITO maps ``species``, ``id``, ``pos``, ``velo`` and ``mass`` to its
    ``Particle Type``, ``Particle Identifier``, ``Position``, ``Velocity``
    and ``Mass``.

Only the fields the run recorded (``output.fields``) are written;
``--fields`` picks some of them. The file is written to a temporary name next
to the target and renamed at the end: an error or an interruption leaves no
partial file.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

import numpy as np

from ..errors import PmparError, RunError
from .reader import Run, open_run

FORMATS = ("gsd", "extxyz")
SUFFIX = {"gsd": ".gsd", "extxyz": ".xyz"}
_BY_SUFFIX = {".gsd": "gsd", ".xyz": "extxyz", ".extxyz": "extxyz"}
#: rows formatted at once when writing extended XYZ (bounds the text held in memory)
_XYZ_CHUNK = 200_000


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are :class:`PmparError` (one line, status 2)."""

    def error(self, message):
        raise PmparError(f"{self.prog}: {message} (see '{self.prog} --help')")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="pmpar export",
        description="Write a run's frames as GSD or extended XYZ, for OVITO.",
    )
    ap.add_argument("outdir", help="the run's output directory (holds particles.h5)")
    ap.add_argument(
        "--format",
        default=None,
        help="gsd or extxyz (default: from the -o suffix .gsd/.xyz/.extxyz, else gsd)",
    )
    ap.add_argument(
        "--frames",
        nargs="+",
        type=int,
        default=[],
        metavar="K",
        help="export these frame numbers only (negative: from the end; default: all)",
    )
    ap.add_argument(
        "--fields",
        nargs="+",
        default=None,
        metavar="NAME",
        help="per-particle fields to write besides position (default: all the run recorded)",
    )
    ap.add_argument(
        "-o",
        "--output",
        default=None,
        help="file to write (default: OUTDIR/particles.gsd or OUTDIR/particles.xyz)",
    )
    add_force_argument(ap)
    return ap


def add_force_argument(ap: argparse.ArgumentParser) -> None:
    """``--force`` (shared by ``pmpar export`` and ``animate``)."""
    ap.add_argument(
        "--force",
        action="store_true",
        help="read a particles.h5 that says it is being written (its run is known to be gone)",
    )


def main(argv: list[str] | None = None) -> int:
    """Run ``pmpar export``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments after ``export`` (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success; 2 for a user error (bad arguments, missing run, a field
        the run did not record), whose one-line message is printed to stderr.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
        fmt = choose_format(args.format, args.output)
        with open_run(args.outdir) as run:
            check_complete(run, "pmpar export", force=args.force)
            path = export_run(run, args.output, fmt, frames=args.frames, fields=args.fields)
    except PmparError as e:
        print(f"pmpar: error: {e}", file=sys.stderr, flush=True)
        return e.exit_status
    except SystemExit as e:  # --help
        return int(e.code or 0)
    print(path)
    return 0


def choose_format(fmt: str | None, output) -> str:
    """The export format from ``--format`` and the suffix of ``-o``.

    Raises
    ------
    pmpar.errors.PmparError
        An unknown format, or a ``-o`` suffix that contradicts ``--format``.
    """
    suffix = Path(output).suffix.lower() if output else ""
    if fmt is not None and fmt not in FORMATS:
        raise PmparError(f"pmpar export: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    by_suffix = _BY_SUFFIX.get(suffix)
    if fmt is None:
        if output and by_suffix is None:
            raise PmparError(
                f"pmpar export: cannot tell the format of {output} from its suffix; "
                f"give --format ({', '.join(FORMATS)})"
            )
        return by_suffix or "gsd"
    if by_suffix is not None and by_suffix != fmt:
        raise PmparError(f"pmpar export: --format {fmt} but -o {output} names a {by_suffix} file")
    return fmt


def check_complete(run: Run, who: str, force: bool = False) -> None:
    """Refuse a run that a ``pmpar run`` is still writing, or one without frames.

    Parameters
    ----------
    run : Run
    who : str
        Command name for the message.
    force : bool, optional
        Go on although the file says it is being written (``--force``: a run
        on another host that is known to have died).

    Raises
    ------
    pmpar.errors.RunError
        ``particles.h5`` is being written (:attr:`Run.writing`), or holds no
        position frame.
    """
    writing = run.writing
    if writing and not force:
        raise RunError(
            f"{who}: {run.path} is still being written (by {writing}); wait until "
            "the run has finished, or give --force if that run is known to be gone"
        )
    if "position" not in run.fields or not run.frames:
        raise RunError(f"{who}: {run.path} has no position frames (output.fields)")


def per_particle_fields(run: Run, fields=None, who: str = "pmpar export") -> list[str]:
    """The recorded fields to write besides ``position`` (all, or those asked for).

    Raises
    ------
    pmpar.errors.RunError
        A field asked for that the run did not record.
    """
    have = [n for n in run.fields if n != "position"]
    if fields is None:
        return have
    for n in fields:
        if n not in run.fields:
            raise RunError(
                f"{who}: {run.path} has no field {n!r} "
                f"(recorded: {', '.join(run.fields) or 'none'}; see output.fields)"
            )
    return [n for n in dict.fromkeys(fields) if n != "position"]


def export_run(run: Run, output=None, fmt: str = "gsd", frames=(), fields=None) -> Path:
    """Write the frames of a run as a GSD or extended XYZ trajectory.

    Parameters
    ----------
    run : Run
        An open run (:func:`pmpar.io.reader.open_run`).
    output : str or os.PathLike, optional
        File to write (default: ``OUTDIR/particles.gsd`` or ``.xyz``).
    fmt : {"gsd", "extxyz"}
        Format.
    frames : sequence of int, optional
        Frame numbers (negative from the end); default: every frame.
    fields : sequence of str, optional
        Per-particle fields besides ``position`` (default: all recorded).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    pmpar.errors.RunError
        No such frame or field, or the file cannot be written. Nothing is
        left behind then.
    """
    if fmt not in FORMATS:
        raise PmparError(f"pmpar export: unknown format {fmt!r} (known: {', '.join(FORMATS)})")
    names = per_particle_fields(run, fields)
    ks = [run.frame_index(k) for k in frames] if len(frames) else list(range(run.frames))
    out = Path(output) if output is not None else run.outdir / f"particles{SUFFIX[fmt]}"
    if out.is_dir():
        raise RunError(f"pmpar export: {out} is a directory; give a file name with -o")
    writer = _write_gsd if fmt == "gsd" else _write_xyz
    with atomic_output(out, "pmpar export") as tmp:
        writer(run, tmp, ks, names)
    return out


@contextlib.contextmanager
def atomic_output(path: Path, who: str):
    """Yield a temporary path next to ``path``; rename it to ``path`` on success.

    On any exception (or Ctrl-C) the temporary file is removed, so no partial
    output is ever left; an ``OSError`` becomes a one-line :class:`RunError`.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise RunError(f"{who}: directory {path.parent} does not exist")
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}{path.suffix}")
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as a file opened for writing would be
        os.replace(tmp, path)
    except OSError as e:
        raise RunError(f"{who}: cannot write {path}: {e.strerror or e}") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def _xyz3(a: np.ndarray) -> np.ndarray:
    """``(N, D)`` as ``(N, 3)`` (zeros in z for 2D)."""
    a = np.asarray(a)
    if a.shape[1] == 3:
        return a
    return np.concatenate([a, np.zeros((a.shape[0], 3 - a.shape[1]), dtype=a.dtype)], axis=1)


def _box(run: Run) -> np.ndarray:
    """Box edges [m], 3 numbers (0 in z for 2D)."""
    if run.box is not None:
        b = np.asarray(run.box, dtype=np.float64)
    else:
        b = np.ptp(run.position(0), axis=0)
    return np.concatenate([b, np.zeros(3 - len(b))])


def _write_gsd(run: Run, path: Path, ks: list[int], names: list[str]) -> None:
    try:
        import gsd.hoomd
    except ImportError:
        raise RunError("pmpar export: the gsd package is not installed (pip install gsd)") from None
    box = _box(run)
    origin = _xyz3(run.origin[None, :])[0]
    centre = origin + 0.5 * box
    types = [str(n) for n in run.species_names] or ["material"]
    with gsd.hoomd.open(str(path), mode="w") as traj:
        for k in ks:
            fr = gsd.hoomd.Frame()
            fr.configuration.step = int(run.steps[k])
            fr.configuration.dimensions = int(run.dim)
            fr.configuration.box = [box[0], box[1], box[2], 0.0, 0.0, 0.0]
            p = fr.particles
            p.N = run.n_particles
            p.types = types
            p.typeid = run.species.astype(np.uint32)
            p.mass = run.mass.astype(np.float32)
            p.position = (_xyz3(run.position(k)) - centre).astype(np.float32)
            fr.log["particles/id"] = run.ids.astype(np.int64)
            for n in names:
                v = run.field(n, k)
                if n == "velocity":
                    p.velocity = _xyz3(v).astype(np.float32)
                else:
                    fr.log[f"particles/{n}"] = v
            fr.log["pmpar/time"] = np.array([run.times[k]], dtype=np.float64)
            fr.log["pmpar/box_origin"] = centre.astype(np.float64)
            traj.append(fr)


def _xyz_columns(run: Run, names: list[str]) -> list[tuple[str, str, int]]:
    """(name, type letter, width) of the extended XYZ columns."""
    cols = [("species", "S", 1), ("id", "I", 1), ("pos", "R", 3), ("mass", "R", 1)]
    for n in names:
        if n == "velocity":
            cols.append(("velo", "R", 3))
        else:
            shape = run._file()["particles/all"][n]["value"].shape[2:]
            width = int(np.prod(shape)) if shape else 1
            width = 3 if width == run.dim and run.dim == 2 else width
            kind = run._file()["particles/all"][n]["value"].dtype.kind
            cols.append((n, "I" if kind in "iu" else "R", width))
    return cols


def _write_xyz(run: Run, path: Path, ks: list[int], names: list[str]) -> None:
    box = _box(run)
    if run.dim == 2:
        box[2] = run.spacing  # a flat cell: give z the thickness of one layer
    origin = _xyz3(run.origin[None, :])[0]
    cols = _xyz_columns(run, names)
    props = ":".join(f"{n}:{t}:{w}" for n, t, w in cols)
    lattice = " ".join(f"{v:.10g}" for v in np.diag(box).ravel())
    species = np.array(
        [str(s).replace(" ", "_") for s in (run.species_names or ["material"])], dtype=object
    )
    sp = species[run.species]
    fmt_of = {"S": "%s", "I": "%d", "R": "%.10g"}
    row_fmt = " ".join(" ".join([fmt_of[t]] * w) for _, t, w in cols) + "\n"
    n = run.n_particles
    with open(path, "w") as fh:
        for k in ks:
            fh.write(f"{n}\n")
            fh.write(
                f'Lattice="{lattice}" Origin="{" ".join(f"{v:.10g}" for v in origin)}" '
                f'pbc="F F F" Time={run.times[k]:.10g} Step={int(run.steps[k])} '
                f"Properties={props}\n"
            )
            arrays = [_xyz3(run.position(k))]
            for name in names:
                v = run.field(name, k)
                arrays.append(_xyz3(v) if v.ndim == 2 and v.shape[1] == run.dim else v)
            for a in range(0, n, _XYZ_CHUNK):
                b = min(n, a + _XYZ_CHUNK)
                parts = [sp[a:b, None], run.ids[a:b, None], arrays[0][a:b], run.mass[a:b, None]]
                for v in arrays[1:]:
                    vv = v[a:b]
                    parts.append(vv.reshape(b - a, -1))
                rows = np.concatenate([np.asarray(p, dtype=object) for p in parts], axis=1)
                fh.write("".join(row_fmt % tuple(r) for r in rows))
