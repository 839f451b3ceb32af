"""XDMF sidecar for ``particles.h5``: open the H5MD file in ParaView or VisIt.

``OUTDIR/particles.xmf`` is a small XML file that describes the arrays already
in ``particles.h5`` (layout in :mod:`pmpar.io.writer`); it copies no data. It
holds one temporal collection with one uniform grid per frame ``t``::

    <Grid GridType="Collection" CollectionType="Temporal">
      <Grid Name="step_100" GridType="Uniform">
        <Time Value="5.372849659117709e-05"/>
        <Topology TopologyType="Polyvertex" NumberOfElements="N" NodesPerElement="1">
          <DataItem Dimensions="N" ...>particles.h5:/particles/all/id</DataItem>
        </Topology>
        <Geometry GeometryType="XY">                 (XYZ in 3D)
          <DataItem ItemType="HyperSlab" Dimensions="N D">
            <DataItem Dimensions="3 3" Format="XML">t 0 0  1 1 1  1 N D</DataItem>
            <DataItem Dimensions="T N D" Format="HDF">
              particles.h5:/particles/all/position/value</DataItem>
          </DataItem>
        </Geometry>
        <Attribute Name="velocity" AttributeType="Vector" Center="Node">  same HyperSlab
        <Attribute Name="fracture_density" AttributeType="Scalar" ...>    [T][N], 3x2 slab
        <Attribute Name="id" / "mass" / "species" ...>   plain HDF items, static [N]
      </Grid>
      ...

A HyperSlab item is ``start / stride / count`` (one row each, one column per
axis of the referenced array) applied to the full ``[T][N][D]`` (or ``[T][N]``)
dataset: start ``(t, 0, 0)``, stride 1, count ``(1, N, D)`` is frame ``t``. Its
``Dimensions`` is the shape of the result with the frame axis of length 1
dropped (``N D``, ``N``), the shape a Geometry or an Attribute of N points
expects. Only fields present in the file get an attribute (``output.fields``
may select some); position is required, since without it there is no geometry.
Fields missing from a file simply do not appear. The HDF file is named relative
to the XML file, so the output directory can be moved or copied as a whole.

The Polyvertex connectivity points at ``/particles/all/id``: the writer stores
row ``i`` of every per-particle array for the particle whose global id is ``i``
(``id[i] == i``), so the ids *are* the point indices ``0 .. N-1``; this keeps
the file free of an extra connectivity array, and gives readers that insist on
an explicit connectivity item (meshio does) one. :func:`write_xdmf` checks
that property on the file it describes.

Notes
-----
Readers. Written for the XDMF readers of VTK, which implement HyperSlab items. VTK's
``vtkXdmfReader`` (``vtkIOXdmf2``, ParaView's "XDMF Reader"; in the ``vtk``
wheel on PyPI) reads these files with the positions of every frame, 2D
geometry and 2D velocity padded with z = 0; ``tests/test_xdmf.py`` checks that
when ``vtk`` is installed (vtk 9.7 checked). That reader logs "Cannot find
DataItem element in geometry xml, no caching possible" for each frame it
reads: its geometry cache (vtkXdmfHeavyData.cxx, ``ReadUniformData``) only
handles a Geometry whose first child is a plain data item, so it reads each
frame afresh, which is what moving particles need; the message is harmless.
ParaView's Xdmf3 readers (not in the wheel) were not tried; the XML uses only
XDMF 3 elements and an explicit connectivity item, which any reader handles.

meshio 5.3 (``meshio.xdmf.TimeSeriesReader``, meshio/xdmf/time_series.py) does
*not* read HyperSlab items, and cannot read any file in which the points move:

* ``_read_data_item`` never looks at ``ItemType`` nor at child DataItems: it
  requires a ``Format`` attribute (``data_item.attrib["Format"]``, so a
  HyperSlab item without one is a ``KeyError``), accepts only ``XML``,
  ``Binary`` or ``HDF`` and for ``HDF`` returns the *whole* dataset named in
  the item's text (``f[()]``), never a part of it;
* ``read_points_cells`` reads the Geometry and the Topology once, from one grid
  (a Uniform grid directly under Domain, else the first one of the
  collection); ``read_data(k)`` reads only ``Time`` and ``Attribute`` of grid
  ``k``, so the geometry of later frames is never read;
* it wants exactly one DataItem in a Topology (a Polyvertex topology with no
  connectivity item is a ``ReadError``), an ``Xdmf`` root with ``Version``
  3.x, one Domain, and not both ``DataType`` and ``NumberType`` on an item.

No single XML can therefore be both "HyperSlab items into the H5MD arrays" and
readable by meshio, short of copying every frame into separate datasets, which
would double the output. This module writes the HyperSlab form, the one the
visualisation tools need, and otherwise keeps to what meshio accepts (Version
3.0, ``DataType`` only, an explicit connectivity item, ``XY``/``XYZ``). The test
checks the file itself three ways: every HDF path, Dimensions and slab against
the H5 file; the values each slab selects against the H5MD arrays; and, when
``vtk`` is importable, VTK's reader on the file as written. meshio, the XDMF
reader in the test dependencies, is run on the same XML in which each
HyperSlab item is replaced by a plain HDF item holding exactly what that slab
selects (and, for the positions of frame ``k``, with grid ``k`` first); the
points and data it returns are compared with the H5MD arrays.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = ["FIELDS", "STATIC", "write_text_atomic", "write_xdmf", "xdmf_text"]

#: Per-frame fields of the H5MD file: (AttributeType, has a component axis, DataType, Precision).
FIELDS = {
    "position": ("Vector", True, "Float", "8"),
    "velocity": ("Vector", True, "Float", "8"),
    "fracture_density": ("Scalar", False, "Float", "8"),
    "fragment": ("Scalar", False, "Int", "8"),
}
#: Static per-particle datasets: (DataType, Precision), all Scalar, shape [N].
STATIC = {
    "id": ("Int", "8"),
    "mass": ("Float", "8"),
    "species": ("Int", "4"),
}
_NUMPY = {("Float", "8"): "float64", ("Int", "8"): "int64", ("Int", "4"): "int32"}
_BASE = "/particles/all"


def _dims(shape: Iterable[int]) -> str:
    return " ".join(str(int(s)) for s in shape)


def _hdf_item(parent, h5_name: str, path: str, shape, dtype: tuple[str, str]):
    item = ET.SubElement(
        parent,
        "DataItem",
        Dimensions=_dims(shape),
        DataType=dtype[0],
        Precision=dtype[1],
        Format="HDF",
    )
    item.text = f"{h5_name}:{path}"
    return item


def _slab(parent, h5_name: str, name: str, t: int, n_stored: int, n: int, dim: int):
    """HyperSlab item selecting frame ``t`` of ``/particles/all/NAME/value``."""
    _, vector, *dtype = FIELDS[name]
    tail = (n, dim) if vector else (n,)
    slab = ET.SubElement(
        parent, "DataItem", ItemType="HyperSlab", Type="HyperSlab", Dimensions=_dims(tail)
    )
    rank = 1 + len(tail)
    sel = ET.SubElement(
        slab, "DataItem", Dimensions=f"3 {rank}", DataType="Int", Precision="8", Format="XML"
    )
    start = (t,) + (0,) * len(tail)
    stride = (1,) * rank
    count = (1,) + tail
    sel.text = " ".join(_dims(row) for row in (start, stride, count))
    _hdf_item(slab, h5_name, f"{_BASE}/{name}/value", (n_stored,) + tail, tuple(dtype))
    return slab


def xdmf_text(
    n_particles: int,
    dim: int,
    times: Sequence[float],
    steps: Sequence[int],
    fields: Iterable[str],
    h5_name: str = "particles.h5",
    stored: Mapping[str, int] | None = None,
) -> str:
    """Build the XDMF 3 XML describing a ``particles.h5`` without opening it.

    Parameters
    ----------
    n_particles : int
        N, the length of every per-particle axis.
    dim : int
        D, 2 (``GeometryType="XY"``) or 3 (``"XYZ"``).
    times : sequence of float
        Time of each frame [s], ``/particles/all/position/time``; its length is
        the number of frames T described (the datasets may hold more, never
        fewer).
    steps : sequence of int
        Step index of each frame, ``/particles/all/position/step`` (used for
        the grid names ``step_K``); same length as `times`.
    fields : iterable of str
        The per-frame fields in the file, a subset of :data:`FIELDS` that
        contains ``"position"``; order does not matter.
    h5_name : str, optional
        The HDF5 file as the XML names it, relative to the XML file's directory
        (a POSIX path, no ``:``).
    stored : mapping of str to int, optional
        Number of frames each field's ``value`` dataset holds, if more than
        ``len(times)`` (the XML states every dataset's true shape); default
        ``len(times)`` for every field.

    Returns
    -------
    str
        The XML document, UTF-8 text ending with a newline.

    Raises
    ------
    ValueError
        On a bad `dim`, an unknown field, no ``"position"``, `times` and
        `steps` of different lengths, a ``:`` in `h5_name`, or a `stored`
        count below ``len(times)``.
    """
    n, dim = int(n_particles), int(dim)
    fields = set(fields)
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, not {dim}")
    if n < 0:
        raise ValueError(f"n_particles must be >= 0, not {n}")
    unknown = fields - set(FIELDS)
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)}; known: {list(FIELDS)}")
    if "position" not in fields:
        raise ValueError("no 'position' field: an XDMF grid needs the particle positions")
    times, steps = list(times), list(steps)
    if len(times) != len(steps):
        raise ValueError(f"{len(times)} times but {len(steps)} steps")
    if ":" in h5_name:
        raise ValueError(f"h5_name {h5_name!r}: XDMF separates file and dataset with ':'")
    n_frames = len(times)
    stored = {name: int((stored or {}).get(name, n_frames)) for name in fields}
    short = {name: k for name, k in stored.items() if k < n_frames}
    if short:
        raise ValueError(f"stored frames {short} < {n_frames} frames described")

    if n_frames == 0:
        return _tree_text(n, dim, times, steps, fields, h5_name, stored)
    # One frame's grid built as XML with sentinels for its time, step and index, then
    # the text repeated with each frame's values: the same document as building every
    # frame's grid (tested), without the cost of serialising T grids per frame
    # written (0.35 ms per frame described: 1 000 frames took 0.35 s per rewrite).
    text = _tree_text(n, dim, [_TIME_SENTINEL], [_STEP_SENTINEL], fields, h5_name, stored,
                      index=_INDEX_SENTINEL)  # fmt: skip
    begin = text.index("   <Grid Name=")
    end = text.rindex("\n  </Grid>\n </Domain>")
    block = text[begin:end]
    marks = (repr(_TIME_SENTINEL), str(_STEP_SENTINEL), str(_INDEX_SENTINEL))
    # each stand-in where the grid has it and nowhere else (not inside n, a stored
    # count or the file name): else the tree, frame by frame
    want = (1, 1, len(fields))  # the time, the name, a hyperslab per field
    if any(text.count(mk) != k or block.count(mk) != k for mk, k in zip(marks, want, strict=True)):
        return _tree_text(n, dim, times, steps, fields, h5_name, stored)
    parts = [
        block.replace(marks[0], repr(float(time)))
        .replace(marks[1], str(int(step)))
        .replace(marks[2], str(t))
        for t, (time, step) in enumerate(zip(times, steps, strict=True))
    ]
    return text[:begin] + "\n".join(parts) + text[end:]


#: stand-ins for one frame's time [s], step and index in the template of xdmf_text
_TIME_SENTINEL = 1.2345678901234567e300
_STEP_SENTINEL = 9_876_543_210_987_651
_INDEX_SENTINEL = 9_876_543_210_987_653


def _tree_text(n, dim, times, steps, fields, h5_name, stored, index=None) -> str:
    """The XDMF document of :func:`xdmf_text` built as an XML tree, frame by frame.

    ``index``: the frame index in the hyperslabs of the (single) frame, if not 0.
    """
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    series = ET.SubElement(
        domain, "Grid", Name="particles", GridType="Collection", CollectionType="Temporal"
    )
    for t, (time, step) in enumerate(zip(times, steps, strict=True)):
        t = t if index is None else index
        grid = ET.SubElement(series, "Grid", Name=f"step_{int(step)}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(float(time)))
        topo = ET.SubElement(
            grid,
            "Topology",
            TopologyType="Polyvertex",
            NumberOfElements=str(n),
            NodesPerElement="1",
        )
        _hdf_item(topo, h5_name, f"{_BASE}/id", (n,), STATIC["id"])
        geo = ET.SubElement(grid, "Geometry", GeometryType="XY" if dim == 2 else "XYZ")
        _slab(geo, h5_name, "position", t, stored["position"], n, dim)
        for name in ("velocity", "fracture_density", "fragment"):
            if name in fields:
                att = ET.SubElement(
                    grid, "Attribute", Name=name, AttributeType=FIELDS[name][0], Center="Node"
                )
                _slab(att, h5_name, name, t, stored[name], n, dim)
        for name, dtype in STATIC.items():
            att = ET.SubElement(grid, "Attribute", Name=name, AttributeType="Scalar", Center="Node")
            _hdf_item(att, h5_name, f"{_BASE}/{name}", (n,), dtype)
    ET.indent(root, space=" ")
    body = ET.tostring(root, encoding="unicode")
    return (
        '<?xml version="1.0" encoding="utf-8"?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n'
        + body
        + "\n"
    )


def write_text_atomic(path, text: str) -> Path:
    """Write `text` to `path` through a temporary file in the same directory.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)place.
    text : str
        Its new content, written as UTF-8.

    Returns
    -------
    Path
        `path`. A reader sees either the old file or the whole new one.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _describe(f) -> dict:
    """Arguments of :func:`xdmf_text` read from an open ``particles.h5``."""
    import numpy as np

    part = f[_BASE]
    if "position" not in part:
        raise ValueError(f"{f.filename}: no {_BASE}/position (output.fields without 'position')")
    pos = part["position/value"]
    if pos.ndim != 3 or pos.shape[2] not in (2, 3):
        raise ValueError(f"{f.filename}: position/value has shape {pos.shape}, not [T][N][2|3]")
    n_frames, n, dim = pos.shape
    fields = [name for name in FIELDS if name in part]
    stored = {}
    for name in fields:
        _, vector, *dtype = FIELDS[name]
        value = part[name]["value"]
        tail = (n, dim) if vector else (n,)
        if value.shape[1:] != tail or value.dtype != np.dtype(_NUMPY[tuple(dtype)]):
            raise ValueError(
                f"{f.filename}: {name}/value is {value.dtype} {value.shape}, "
                f"expected {_NUMPY[tuple(dtype)]} [T]{list(tail)}"
            )
        # a frame is complete once every field and the step and time have it (the
        # writer grows the values first, then the step and time they share)
        stored[name] = value.shape[0]
        n_frames = min(n_frames, value.shape[0], part[name]["time"].shape[0])
    for name, dtype in STATIC.items():
        if name not in part or part[name].shape != (n,) or part[name].dtype != _NUMPY[dtype]:
            raise ValueError(f"{f.filename}: {_BASE}/{name} is not {_NUMPY[dtype]} [{n}]")
    if not np.array_equal(part["id"][()], np.arange(n)):
        raise ValueError(f"{f.filename}: {_BASE}/id is not 0..N-1 in row order")
    return {
        "n_particles": n,
        "dim": dim,
        "times": part["position/time"][:n_frames].tolist(),
        "steps": part["position/step"][:n_frames].tolist(),
        "fields": fields,
        "stored": stored,
    }


def write_xdmf(h5_path, xmf_path=None) -> Path:
    """Write the XDMF file that describes an H5MD ``particles.h5``.

    Opens `h5_path` read-only with the serial driver: the writer must have
    closed (or at least flushed) it, and no handle of this process may hold it
    open with the ``mpio`` driver. Code that has the file open itself uses
    :func:`xdmf_text` and :func:`write_text_atomic` instead.

    Parameters
    ----------
    h5_path : str or os.PathLike
        The ``particles.h5`` to describe.
    xmf_path : str or os.PathLike, optional
        Where to write; default ``particles.xmf`` beside `h5_path`. The XML
        names `h5_path` relative to this file's directory.

    Returns
    -------
    Path
        `xmf_path`, written atomically (temporary file and ``os.replace``).

    Raises
    ------
    ValueError
        If the file has no positions, or arrays whose shape or type differ
        from the H5MD layout of :mod:`pmpar.io.writer`.
    OSError
        If a file cannot be read or written.
    """
    import h5py

    h5_path = Path(h5_path)
    xmf_path = h5_path.with_name("particles.xmf") if xmf_path is None else Path(xmf_path)
    with h5py.File(h5_path, "r") as f:
        args = _describe(f)
    rel = os.path.relpath(h5_path.resolve(), xmf_path.resolve().parent)
    text = xdmf_text(h5_name=Path(rel).as_posix(), **args)
    return write_text_atomic(xmf_path, text)
