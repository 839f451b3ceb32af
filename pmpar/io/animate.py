"""``pmpar animate OUTDIR``: the run as a film, GIF or MP4 (serial, no MPI needed).

One picture per frame of ``particles.h5`` (the body pictures of ``pmpar
plot``: same views, colours and title), drawn into one figure whose limits
and colour scale cover every frame, and written

* as GIF with Pillow (``-o FILE.gif``, the default ``OUTDIR/plots/animation.gif``),
* as MP4 (H.264) with the ffmpeg binary of the ``imageio-ffmpeg`` package
  (``-o FILE.mp4``; an ``ffmpeg`` on ``PATH`` is used if that package is missing).

A progress line on stderr counts the frames. Frames are read one at a time.
The film is written under a temporary name and renamed at the end, so an
error or Ctrl-C leaves no partial file.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from ..errors import PmparError, RunError
from .export import add_force_argument, atomic_output, check_complete
from .plot import BodyFigure, _Parser, add_view_arguments, body_view, check_colour
from .reader import Run, open_run

SUFFIXES = (".gif", ".mp4")


def _parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="pmpar animate",
        description="An animation of a run: the body coloured by fracture density "
        "(or speed, fragment, ...), one picture per frame.",
    )
    ap.add_argument("outdir", help="the run's output directory (holds particles.h5)")
    ap.add_argument(
        "-o",
        "--output",
        default=None,
        help="FILE.gif or FILE.mp4 (default: OUTDIR/plots/animation.gif)",
    )
    ap.add_argument("--fps", type=float, default=5.0, help="frames per second (5)")
    ap.add_argument("--dpi", type=int, default=100, help="resolution [dots per inch] (100)")
    ap.add_argument(
        "--frames",
        nargs="+",
        type=int,
        default=[],
        metavar="K",
        help="only these frame numbers (negative: from the end; default: all)",
    )
    add_view_arguments(ap)
    add_force_argument(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run ``pmpar animate``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments after ``animate`` (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success; 2 for a user error (bad arguments, missing run, a
        colour field the run did not record), one line on stderr.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = _parser().parse_args(argv)
        if not 20 <= args.dpi <= 600:
            raise PmparError(f"pmpar animate: --dpi must be in 20..600, got {args.dpi}")
        if not 0.1 <= args.fps <= 100:
            raise PmparError(f"pmpar animate: --fps must be in 0.1..100, got {args.fps}")
        out = Path(args.output) if args.output else None
        if out is not None and out.suffix.lower() not in SUFFIXES:
            raise PmparError(
                f"pmpar animate: -o {out}: give a .gif or .mp4 file (got {out.suffix or 'none'})"
            )
        with open_run(args.outdir) as run:
            path = animate_run(
                run, out, frames=args.frames, fps=args.fps, dpi=args.dpi,
                color=args.color, section=args.section, face=args.face, force=args.force,
            )  # fmt: skip
    except PmparError as e:
        print(f"pmpar: error: {e}", file=sys.stderr, flush=True)
        return e.exit_status
    except SystemExit as e:  # --help
        return int(e.code or 0)
    print(path)
    return 0


class Progress:
    """A progress line on a stream: ``pmpar animate: [#####-----] 5/10 frames, 2.1 s``.

    On a terminal the line is rewritten in place; otherwise it is printed at
    the start, every tenth of the way and at the end.
    """

    def __init__(self, total: int, what: str, stream=None, width: int = 30):
        self.total, self.what, self.width = max(int(total), 1), what, width
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._shown = -1

    def update(self, done: int) -> None:
        tenth = 10 * done // self.total
        if not self.tty and tenth == self._shown and done != self.total:
            return
        self._shown = tenth
        fill = self.width * done // self.total
        bar = "#" * fill + "-" * (self.width - fill)
        text = (
            f"{self.what}: [{bar}] {done}/{self.total} frames, "
            f"{time.perf_counter() - self.t0:.1f} s"
        )
        end = "\n" if (not self.tty or done == self.total) else ""
        self.stream.write(("\r" if self.tty else "") + text + end)
        self.stream.flush()


def _writer(path: Path, fps: float):
    """A matplotlib animation writer for ``path``'s suffix."""
    from matplotlib import animation, rcParams

    if path.suffix.lower() == ".gif":
        return animation.PillowWriter(fps=fps)
    exe = None
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        exe = shutil.which("ffmpeg")
    if exe is None:
        raise RunError(
            "pmpar animate: MP4 needs ffmpeg: pip install imageio-ffmpeg, or write a .gif"
        )
    rcParams["animation.ffmpeg_path"] = exe
    return animation.FFMpegWriter(
        fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p", "-loglevel", "error"]
    )


def animate_run(
    run: Run,
    output=None,
    frames=(),
    fps: float = 5.0,
    dpi: int = 100,
    color: str = "fracture_density",
    section=None,
    face=None,
    progress=True,
    force=False,
) -> Path:
    """Write an animation of a run.

    Parameters
    ----------
    run : Run
        An open run.
    output : str or os.PathLike, optional
        ``.gif`` or ``.mp4`` file (default: ``OUTDIR/plots/animation.gif``).
    frames : sequence of int, optional
        Frame numbers (negative from the end); default: every frame.
    fps : float, optional
        Frames per second of the film.
    dpi : int, optional
        Resolution [dots per inch].
    color, section, face : optional
        As for ``pmpar plot`` (:func:`pmpar.io.plot.body_view`,
        :func:`pmpar.io.plot.colour_values`).
    progress : bool, optional
        Print the progress line on stderr.
    force : bool, optional
        Read a file that says it is still being written
        (:func:`pmpar.io.export.check_complete`).

    Returns
    -------
    pathlib.Path
        The file written.

    Raises
    ------
    pmpar.errors.RunError
        No frames, a colour field or frame the run does not have, a run still
        being written, no ffmpeg for MP4; nothing is written then.
    """
    import matplotlib

    matplotlib.use("Agg")

    check_complete(run, "pmpar animate", force=force)
    check_colour(run, color)
    view = body_view(run, section=section, face=face)
    ks = [run.frame_index(k) for k in frames] if len(frames) else list(range(run.frames))
    if output is None:
        out = run.outdir / "plots" / "animation.gif"
        out.parent.mkdir(parents=True, exist_ok=True)
    else:
        out = Path(output)
    if out.suffix.lower() not in SUFFIXES:
        raise RunError(f"pmpar animate: {out}: give a .gif or .mp4 file")
    writer = _writer(out, fps)
    bonds = run.broken_bonds()
    bar = Progress(len(ks), "pmpar animate") if progress else None
    bf = BodyFigure(run, view, color, dpi, frames=ks)
    try:
        with atomic_output(out, "pmpar animate") as tmp:
            with writer.saving(bf.fig, str(tmp), dpi):
                for i, k in enumerate(ks):
                    bf.draw(k, bonds, title_extra=f" [frame {k + 1}/{run.frames}]")
                    writer.grab_frame()
                    if bar:
                        bar.update(i + 1)
    finally:
        bf.close()
    return out
