"""Snapshot write-rate benchmark: pmpar's collective frame write vs the raw disk.

usage: mpirun -n P python scaling/bench_io.py [--n 1e6] [--dim 3] [--frames 3]
       [--dir /tmp] [--json scaling/results/io.json] [--step-rate R --every 100]
       [--api rows|h5py|independent] [--chunk 65536] [--fill-time default|never|alloc]
       [--align BYTES] [--hint key=value ...] [--no-flush]

Both measurements write one snapshot's worth of bytes, ``N * (2 D + 1) * 8``
(position, velocity, fracture_density in float64), on the same disk, and they
alternate (raw, frame, raw, frame, ...) so that both see the same state of a
disk whose rate drifts; medians over ``--frames`` pairs are reported.

raw
    Rank 0 alone writes a fresh file of that size sequentially in 64 MiB blocks
    with ``os.write``. ``cache``: time until the last ``write`` returns (the data
    is in the page cache); ``fsync``: including ``os.fsync`` (the data is on disk).

frame
    All ranks have one HDF5 file open with ``driver="mpio"`` and the writer's
    layout (``/particles/all/<field>/{step,time,value}``, value ``[T][N][D]`` /
    ``[T][N]``, chunks ``(1, min(N, 65536), D)``); rank r owns the contiguous gids
    ``[N r / P, N (r + 1) / P)``. A frame is what ``H5MDWriter.frame`` does:
    resize step/time/value, one collective ``pmpar.io.parallel.write_rows`` per
    field, rank 0 writes step and time, ``f.flush()``; it is timed from the first
    resize to the end of the flush (all ranks, barriers around). With the mpio
    driver ``H5Fflush`` calls ``MPI_File_sync``, i.e. fsync: the frame is on disk
    when it returns (an extra ``os.fsync`` after it, timed as ``frame+fsync``,
    finds nothing left to write). So the fair comparison is frame against raw
    with fsync (``ratio``); ``ratio_cache`` compares it with the page-cache rate.

With ``--step-rate`` (particle-steps/s from scaling/bench_throughput.py at the
same N and ranks) the cost of one snapshot every ``--every`` steps (pmpar's
default ``output.every = 100``) is printed: ``t_frame / (every N / rate + t_frame)``.

Options to investigate the collective write: ``--api h5py`` writes
``dset[t, lo:hi] = data`` inside ``with dset.collective``, ``--api independent``
the same without collective transfers; ``--chunk`` rows per chunk (0: one chunk
per rank block); ``--fill-time`` the datasets' fill time (``never`` skips the
zero fill HDF5 does when a resize allocates the new frame's chunks);
``--align`` the file's ``alignment_interval`` (threshold 64 KiB); ``--hint``
MPI-IO hints (e.g. ``romio_cb_write=enable``); ``--no-flush`` leaves out
``f.flush()`` (the data stays in the page cache). Open MPI's MPI-IO component
is chosen with ``OMPI_MCA_io=ompio|romio321`` in the environment and recorded.
Everything is written in a temporary directory under ``--dir``, deleted at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from _common import commit, cpu_model
from mpi4py import MPI

from pmpar.io.parallel import write_rows

BLOCK = 64 << 20
FIELDS = ("position", "velocity", "fracture_density")


def filesystem(path: Path) -> str:
    try:
        out = subprocess.run(["df", "-T", str(path)], capture_output=True, text=True).stdout
        dev, fstype = out.splitlines()[1].split()[:2]
        return f"{dev} {fstype}"
    except (OSError, IndexError, ValueError):
        return "unknown"


def prepare(memory: str, nbytes: int) -> None:
    """Put the memory a timed write takes as page cache into a known state.

    ``warm``: touch and free ``nbytes`` (+ 8 MiB) just before, so that the page
    cache gets recently used pages. Without it, on a VM that hands free memory
    back to its host within seconds (this one: Firecracker, virtio-balloon free
    page reporting), every page the page cache takes costs a host fault
    (~150-250 MB/s instead of ~3-4 GB/s), and which write gets recycled pages
    is luck. ``as-is``: nothing is done and the raw files are kept until the end,
    so raw writes and frames both take new pages, as a run whose page cache
    grows with every frame does.
    """
    if memory == "warm":
        buf = np.ones(nbytes + (8 << 20), dtype=np.uint8)
        del buf


def raw_write(path: Path, nbytes: int, block: np.ndarray) -> tuple[float, float]:
    """Write ``nbytes`` sequentially; returns (seconds to last write, seconds incl. fsync)."""
    mv = memoryview(block)
    t0 = time.perf_counter()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        left = nbytes
        while left:
            n = os.write(fd, mv[: min(left, len(mv))])
            left -= n
        t1 = time.perf_counter()
        os.fsync(fd)
        t2 = time.perf_counter()
    finally:
        os.close(fd)
    return t1 - t0, t2 - t0


def make_file(path, comm, a, n, d, chunk):
    kw = {}
    if a.align:
        kw = {"alignment_threshold": 65536, "alignment_interval": a.align}
    info = MPI.Info.Create()
    for h in a.hint:
        k, _, v = h.partition("=")
        info.Set(k, v)
    f = h5py.File(path, "w", driver="mpio", comm=comm, info=info, **kw)
    info.Free()
    part = f.create_group("particles/all")
    tails = {"position": (d,), "velocity": (d,), "fracture_density": ()}
    ckw = {} if a.fill_time == "default" else {"fill_time": a.fill_time}
    for name in FIELDS:
        g = part.create_group(name)
        g.create_dataset("step", (0,), maxshape=(None,), dtype=np.int64, chunks=(256,))
        g.create_dataset("time", (0,), maxshape=(None,), dtype=np.float64, chunks=(256,))
        tail = tails[name]
        g.create_dataset(
            "value",
            (0, n) + tail,
            maxshape=(None, n) + tail,
            dtype=np.float64,
            chunks=(1, chunk) + tail,
            **ckw,
        )
    f.flush()
    return f


def frame(f, comm, a, t, lo, hi, gid, data, phases):
    """One frame as H5MDWriter.frame writes it; adds its phase times to ``phases``."""
    part = f["particles/all"]
    rank = comm.Get_rank()
    for name in FIELDS:
        g = part[name]
        c0 = time.perf_counter()
        for key in ("step", "time", "value"):
            g[key].resize(t + 1, axis=0)
        c1 = time.perf_counter()
        dset = g["value"]
        if a.api == "rows":
            write_rows(dset, gid, data[name], frame=t)
        elif a.api == "h5py":
            with dset.collective:
                dset[t, lo:hi] = data[name]
        else:
            dset[t, lo:hi] = data[name]
        c2 = time.perf_counter()
        if rank == 0:
            g["step"][t] = 100 * t
            g["time"][t] = 1e-7 * t
        c3 = time.perf_counter()
        phases["resize"] += c1 - c0
        phases["write_" + name] += c2 - c1
        phases["step_time"] += c3 - c2
    c0 = time.perf_counter()
    if not a.no_flush:
        f.flush()
    phases["flush"] += time.perf_counter() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=float, default=1e6, help="particles")
    ap.add_argument("--dim", type=int, default=3, choices=(2, 3))
    ap.add_argument("--frames", type=int, default=3, help="raw/frame pairs (medians kept)")
    ap.add_argument("--dir", default="/tmp", help="a temporary directory is made in here")
    ap.add_argument("--json", default=None, help="append one JSON record to this file")
    ap.add_argument("--step-rate", type=float, default=None, help="particle-steps/s")
    ap.add_argument("--every", type=int, default=100, help="steps between snapshots")
    ap.add_argument("--api", default="rows", choices=("rows", "h5py", "independent"))
    ap.add_argument("--chunk", type=int, default=65536, help="rows per chunk (0: N/P)")
    ap.add_argument("--fill-time", default="default", choices=("default", "never", "alloc"))
    ap.add_argument("--align", type=int, default=0, help="HDF5 alignment_interval [B]")
    ap.add_argument("--hint", action="append", default=[], help="MPI-IO hint key=value")
    ap.add_argument("--memory", default="warm", choices=("warm", "as-is"), help="see prepare()")
    ap.add_argument("--no-flush", action="store_true", help="frames without f.flush()")
    a = ap.parse_args()

    comm = MPI.COMM_WORLD
    rank, size = comm.Get_rank(), comm.Get_size()
    n, d = int(a.n), a.dim
    lo, hi = n * rank // size, n * (rank + 1) // size
    chunk = max(1, min(n, a.chunk if a.chunk > 0 else -(-n // size)))
    bytes_per_frame = n * (2 * d + 1) * 8

    tmp = None
    if rank == 0:
        tmp = tempfile.mkdtemp(prefix="pmpar_bench_io_", dir=a.dir)
    tmp = Path(comm.bcast(tmp, root=0))
    try:
        rng = np.random.default_rng(1 + rank)
        m = hi - lo
        data = {
            "position": rng.random((m, d)),
            "velocity": rng.random((m, d)),
            "fracture_density": rng.random(m),
        }
        gid = np.arange(lo, hi, dtype=np.int64)
        block = None
        if rank == 0:
            block = rng.integers(0, 256, min(BLOCK, bytes_per_frame), dtype=np.uint8)
        path = tmp / "particles.h5"
        f = make_file(str(path), comm, a, n, d, chunk)
        fd = os.open(path, os.O_RDONLY) if rank == 0 else None
        phases = dict.fromkeys(
            ["resize", *("write_" + k for k in FIELDS), "step_time", "flush"], 0.0
        )
        raw_cache, raw_fsync, t_frame, t_fsync, per_frame = [], [], [], [], []
        # raw write and snapshot frame alternate, so that both see the same
        # state of the (shared, virtual) disk; medians and paired ratios are kept
        for t in range(a.frames):
            if rank == 0:
                # warm: the file goes at once (its pages are recycled); as-is: it
                # stays until the end, so raw writes, like frames, take new pages
                raw = tmp / f"raw{t}.bin"
                os.sync()
                prepare(a.memory, bytes_per_frame)
                rc, rf = raw_write(raw, bytes_per_frame, block)
                if a.memory == "warm":
                    raw.unlink()
                raw_cache.append(rc)
                raw_fsync.append(rf)
                os.sync()
            before = dict(phases)
            comm.Barrier()
            prepare(a.memory, bytes_per_frame // size)
            comm.Barrier()
            t0 = time.perf_counter()
            frame(f, comm, a, t, lo, hi, gid, data, phases)
            comm.Barrier()
            t1 = time.perf_counter()
            if rank == 0:
                os.fsync(fd)
            comm.Barrier()
            t2 = time.perf_counter()
            t_frame.append(t1 - t0)
            t_fsync.append(t2 - t0)
            per_frame.append({k: round(v - before[k], 4) for k, v in phases.items()})
        f.close()
        on_disk = 0
        if rank == 0:
            os.close(fd)
            on_disk = os.stat(path).st_size
    finally:
        comm.Barrier()
        if rank == 0:
            shutil.rmtree(tmp, ignore_errors=True)

    if rank != 0:
        return
    med = statistics.median
    mb = bytes_per_frame / 1e6
    s_frame, s_fsync = med(t_frame), med(t_fsync)
    r_cache, r_fsync = med(raw_cache), med(raw_fsync)
    rec = {
        "benchmark": "io",
        "machine": platform.node(),
        "cpu": cpu_model(),
        "nproc": os.cpu_count(),
        "filesystem": filesystem(tmp.parent),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "commit": commit(),
        "ranks": size,
        "n": n,
        "dim": d,
        "frames": a.frames,
        "bytes_per_frame": bytes_per_frame,
        "raw_MBps": mb / r_fsync,
        "raw_cache_MBps": mb / r_cache,
        "write_MBps": mb / s_frame,
        "write_fsync_MBps": mb / s_fsync,
        "ratio": med(r / w for r, w in zip(raw_fsync, t_frame, strict=True)),
        "ratio_cache": med(r / w for r, w in zip(raw_cache, t_frame, strict=True)),
        "s_per_frame": s_frame,
        "s_per_frame_fsync": s_fsync,
        "frame_s": t_frame,
        "frame_fsync_s": t_fsync,
        "raw_s": raw_fsync,
        "raw_cache_s": raw_cache,
        "phases_rank0_s": {k: v / a.frames for k, v in phases.items()},
        "frame_phases_rank0_s": per_frame,
        "file_bytes": on_disk,
        "api": a.api,
        "chunk_rows": chunk,
        "fill_time": a.fill_time,
        "align": a.align,
        "hints": a.hint,
        "flush": not a.no_flush,
        "memory": a.memory,
        "mpi_io": os.environ.get("OMPI_MCA_io", "default"),
        "mpi": MPI.Get_library_version().splitlines()[0].strip().rstrip("\x00"),
        "hdf5": h5py.version.hdf5_version,
    }
    print(
        f"{size} rank(s), N = {n:.3g}, D = {d}: {mb:.1f} MB per frame, "
        f"file {on_disk / 1e6:.1f} MB after {a.frames} frames (medians of {a.frames})\n"
        f"  raw    cache {mb / r_cache:8.1f} MB/s   fsync {mb / r_fsync:8.1f} MB/s\n"
        f"  frame        {mb / s_frame:8.1f} MB/s   ({s_frame:.3f} s; "
        f"+ os.fsync {s_fsync:.3f} s)\n"
        f"  ratio frame/raw: {rec['ratio']:.2f} (raw with fsync, fair), "
        f"{rec['ratio_cache']:.2f} (raw to page cache)\n"
        f"  phases (rank 0, s/frame): "
        + ", ".join(f"{k} {v / a.frames:.3f}" for k, v in phases.items())
    )
    if a.step_rate:
        t_steps = a.every * n / a.step_rate
        rec["step_rate"] = a.step_rate
        rec["every"] = a.every
        rec["snapshot_overhead"] = s_frame / (t_steps + s_frame)
        print(
            f"  snapshot every {a.every} steps: {t_steps:.2f} s of steps + {s_frame:.3f} s "
            f"of output = {100 * rec['snapshot_overhead']:.2f} % of run time"
        )
    print(json.dumps(rec))
    if a.json:
        p = Path(a.json)
        p.parent.mkdir(parents=True, exist_ok=True)
        with p.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")


if __name__ == "__main__":
    main()
