"""XDMF sidecar (pmpar.io.xdmf): structure against the H5 file, and real readers.

Three small real runs (2D triangular, 3D FCC, 2D with ``output.fields =
["position"]``) are described by :func:`write_xdmf`; every test checks the
resulting ``particles.xmf`` against ``particles.h5``:

* its own evaluation of every DataItem (HDF paths, Dimensions, types, the
  HyperSlab start/stride/count) gives back the H5MD arrays of each frame;
* meshio, which cannot evaluate HyperSlab items (see the module docstring of
  pmpar.io.xdmf), reads the same XML with each HyperSlab item replaced by a
  plain HDF item holding what it selects;
* VTK's XDMF reader (ParaView's), when the ``vtk`` wheel is installed, reads
  the file as written.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree as ET

import h5py
import numpy as np
import pytest
from conftest import ROOT

from pmpar.io.xdmf import FIELDS, write_xdmf, xdmf_text

FCC_DECK = """
[lattice]
kind = "fcc"
spacing = 0.01
size = [0.05, 0.04, 0.04]
[[material]]
name = "m"
density = 2400.0
law = "linear"
E = 30.0e9
r_t = 1.0015
[initial]
random_velocity = 5.0
seed = 2
[run]
steps = 20
[output]
every = 10
"""
PUNCH_SETS = ["lattice.spacing=0.005", "run.t_end=1e-4", "output.every=100"]
RUNS = {
    "2d": ("punch", PUNCH_SETS),
    "3d": ("fcc", []),
    "2d_position_only": ("punch", PUNCH_SETS + ['output.fields=["position"]']),
}
NUMPY = {("Float", "8"): np.float64, ("Int", "8"): np.int64, ("Int", "4"): np.int32}
P = "/particles/all"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run the three decks once (about 1.5 s each); {name: outdir}."""
    base = tmp_path_factory.mktemp("xdmf_runs")
    (base / "fcc.toml").write_text(FCC_DECK)
    decks = {"punch": ROOT / "jobs" / "punch.toml", "fcc": base / "fcc.toml"}
    out = {}
    for name, (deck, sets) in RUNS.items():
        cmd = [sys.executable, "-m", "pmpar", "run", str(decks[deck]), "-o", str(base / name)]
        cmd += ["--overwrite", "--quiet"]
        for s in sets:
            cmd += ["--set", s]
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        out[name] = base / name
    return out


@pytest.fixture(params=list(RUNS))
def run(request, runs):
    """(outdir, particles.xmf written by write_xdmf) for each run."""
    outdir = runs[request.param]
    xmf = write_xdmf(outdir / "particles.h5")
    assert xmf == outdir / "particles.xmf"
    return outdir, xmf


def h5md(outdir: Path) -> dict:
    """The H5MD arrays of a run, read with plain h5py."""
    with h5py.File(outdir / "particles.h5", "r") as f:
        part = f[P]
        arrays = {k: part[k][()] for k in ("id", "mass", "species")}
        arrays["fields"] = [k for k in FIELDS if k in part]
        for k in arrays["fields"]:
            arrays[k] = part[k]["value"][()]
        arrays["time"] = part["position/time"][()]
        arrays["step"] = part["position/step"][()]
    return arrays


def frame_value(arrays: dict, name: str, k: int) -> np.ndarray:
    """What the Geometry (name "position") or Attribute NAME of frame k must hold."""
    return arrays[name][k] if name in FIELDS else arrays[name]


# ----------------------------------------------------------------------
# Evaluating DataItems the way the XDMF model defines them
# ----------------------------------------------------------------------
class Items:
    """Evaluates XDMF DataItems against the HDF5 files they name, checking as it goes."""

    def __init__(self, xmf: Path):
        self.dir = xmf.parent
        self.files: dict[Path, h5py.File] = {}
        self.hdf_paths: set[str] = set()

    def close(self):
        for f in self.files.values():
            f.close()

    @staticmethod
    def dims(item) -> tuple[int, ...]:
        return tuple(int(x) for x in item.get("Dimensions").split())

    @staticmethod
    def dtype(item):
        assert item.get("NumberType") is None, "DataType only (meshio rejects both)"
        return np.dtype(NUMPY[item.get("DataType", "Float"), item.get("Precision", "4")])

    def dataset(self, item) -> h5py.Dataset:
        """The HDF5 dataset of a Format="HDF" item, with its Dimensions and type checked."""
        assert item.get("Format") == "HDF"
        name, path = item.text.strip().split(":")
        assert not os.path.isabs(name), "the HDF file must be named relative to the XML file"
        full = (self.dir / name).resolve()
        if full not in self.files:
            self.files[full] = h5py.File(full, "r")
        f = self.files[full]
        assert path in f, f"{path} not in {name}"
        ds = f[path]
        assert isinstance(ds, h5py.Dataset)
        assert ds.shape == self.dims(item), f"{path}: {ds.shape} vs Dimensions {self.dims(item)}"
        assert ds.dtype == self.dtype(item), f"{path}: {ds.dtype} vs {self.dtype(item)}"
        self.hdf_paths.add(path)
        return ds

    def slab(self, item):
        """(start, stride, count, dataset) of a HyperSlab item, checked for consistency."""
        children = list(item)
        assert len(children) == 2
        sel, src = children
        assert sel.get("Format") == "XML"
        ds = self.dataset(src)
        rank = len(ds.shape)
        assert self.dims(sel) == (3, rank)
        start, stride, count = np.array(sel.text.split(), dtype=self.dtype(sel)).reshape(3, rank)
        assert (start >= 0).all() and (stride >= 1).all() and (count >= 1).all()
        assert (start + (count - 1) * stride < np.array(ds.shape)).all(), "slab outside the data"
        assert np.prod(self.dims(item)) == np.prod(count)
        return start, stride, count, ds

    def value(self, item) -> np.ndarray:
        if item.get("ItemType", "Uniform") == "HyperSlab":
            start, stride, count, ds = self.slab(item)
            sl = tuple(
                slice(a, a + (c - 1) * s + 1, s)
                for a, s, c in zip(start, stride, count, strict=True)
            )
            return ds[sl].reshape(self.dims(item))
        assert item.get("ItemType", "Uniform") == "Uniform"
        if item.get("Format") == "XML":
            return np.array(item.text.split(), dtype=self.dtype(item)).reshape(self.dims(item))
        return self.dataset(item)[()]


def one_item(el):
    children = [c for c in el if c.tag == "DataItem"]
    assert len(children) == 1
    return children[0]


def frames(xmf: Path) -> list:
    root = ET.parse(xmf).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    (domain,) = list(root)
    assert domain.tag == "Domain"
    (series,) = list(domain)
    assert series.tag == "Grid"
    assert series.get("GridType") == "Collection"
    assert series.get("CollectionType") == "Temporal"
    assert all(g.tag == "Grid" and g.get("GridType") == "Uniform" for g in series)
    return list(series)


# ----------------------------------------------------------------------
def test_every_item_matches_the_h5_file_and_selects_its_frame(run):
    outdir, xmf = run
    a = h5md(outdir)
    n_frames, n, d = a["position"].shape
    assert n_frames >= 3 and not np.array_equal(a["position"][0], a["position"][-1])
    grids = frames(xmf)
    assert len(grids) == n_frames
    items = Items(xmf)
    try:
        for k, grid in enumerate(grids):
            assert grid.get("Name") == f"step_{a['step'][k]}"
            (time,) = grid.findall("Time")
            assert float(time.get("Value")) == a["time"][k]

            (topo,) = grid.findall("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            assert topo.get("NumberOfElements") == str(n) and topo.get("NodesPerElement") == "1"
            np.testing.assert_array_equal(items.value(one_item(topo)), np.arange(n))

            (geo,) = grid.findall("Geometry")
            assert geo.get("GeometryType") == {2: "XY", 3: "XYZ"}[d]
            slab = one_item(geo)
            assert slab.get("ItemType") == "HyperSlab"
            start, stride, count, ds = items.slab(slab)
            assert ds.name == f"{P}/position/value" and ds.shape == (n_frames, n, d)
            assert start.tolist() == [k, 0, 0] and stride.tolist() == [1, 1, 1]
            assert count.tolist() == [1, n, d]
            assert items.dims(slab) == (n, d)
            np.testing.assert_array_equal(items.value(slab), a["position"][k])

            attrs = {att.get("Name"): att for att in grid.findall("Attribute")}
            want = [f for f in ("velocity", "fracture_density", "fragment") if f in a["fields"]]
            assert list(attrs) == want + ["id", "mass", "species"]
            for name, att in attrs.items():
                assert att.get("Center") == "Node"
                vector = name == "velocity"
                assert att.get("AttributeType") == ("Vector" if vector else "Scalar")
                item = one_item(att)
                if name in FIELDS:
                    start, stride, count, ds = items.slab(item)
                    assert ds.name == f"{P}/{name}/value"
                    tail = [n, d] if vector else [n]
                    assert start.tolist() == [k] + [0] * len(tail)
                    assert stride.tolist() == [1] * (1 + len(tail))
                    assert count.tolist() == [1] + tail
                else:
                    assert item.get("ItemType") is None
                    assert items.dataset(item).name == f"{P}/{name}"
                np.testing.assert_array_equal(items.value(item), frame_value(a, name, k))
    finally:
        items.close()
    static = {f"{P}/{name}" for name in ("id", "mass", "species")}
    assert items.hdf_paths == {f"{P}/{f}/value" for f in a["fields"]} | static


def test_writer_can_build_the_same_text_without_opening_the_file(run):
    outdir, xmf = run
    a = h5md(outdir)
    n_frames, n, d = a["position"].shape
    text = xdmf_text(n, d, a["time"], a["step"], a["fields"], "particles.h5")
    assert xmf.read_text() == text
    # field order does not matter, and the default file name is particles.h5
    assert xdmf_text(n, d, a["time"], a["step"], reversed(a["fields"])) == text
    assert not [p for p in outdir.iterdir() if p.name.endswith(".tmp")]


def test_the_frame_template_gives_the_document_built_frame_by_frame():
    # xdmf_text repeats one frame's grid, built with stand-ins, with each frame's
    # values: the text is that of the XML tree with every frame's grid (any field
    # set, 2D and 3D, datasets holding more frames), and it falls back to the tree
    # where a stand-in's digits also appear elsewhere (here: as the particle count)
    from pmpar.io import xdmf

    for n_frames in (0, 1, 2, 5):
        times = [k * 1.0e-4 + 1.0e-9 / 3 for k in range(n_frames)]
        steps = [500 * k + 3 for k in range(n_frames)]
        for dim in (2, 3):
            for fields in (["position"], ["position", "fragment"], list(FIELDS)):
                for extra in (0, 2):
                    stored = {f: n_frames + extra for f in fields}
                    want = xdmf._tree_text(17, dim, times, steps, set(fields), "p.h5", stored)
                    got = xdmf_text(17, dim, times, steps, fields, "p.h5", stored=stored)
                    assert got == want, (n_frames, dim, fields, extra)
    n = int(str(xdmf._INDEX_SENTINEL) + "1")  # the index stand-in's digits inside n
    stored = {"position": 2}
    want = xdmf._tree_text(n, 2, [0.0, 1.0], [0, 7], {"position"}, "p.h5", stored)
    assert xdmf_text(n, 2, [0.0, 1.0], [0, 7], ["position"], "p.h5") == want
    assert str(xdmf._INDEX_SENTINEL) not in want.replace(str(n), "")


# ----------------------------------------------------------------------
# meshio
# ----------------------------------------------------------------------
def meshio_variant(xmf: Path, first: int, name: str) -> Path:
    """The XML of `xmf` with every HyperSlab item replaced by a plain HDF item.

    The replacement holds exactly what the slab selects (evaluated by
    :class:`Items`), in ``NAME.h5`` beside ``NAME.xmf``; grid `first` is moved
    to the front of the collection (meshio takes the points from the first
    grid only). Everything else is the XML as written.
    """
    tree = ET.parse(xmf)
    series = tree.getroot().find("Domain/Grid")
    grids = list(series)
    for g in grids:
        series.remove(g)
    for g in grids[first:] + grids[:first]:
        series.append(g)
    items = Items(xmf)
    try:
        with h5py.File(xmf.parent / f"{name}.h5", "w") as out:
            for i, parent in enumerate(tree.iter()):
                for item in [c for c in parent if c.get("ItemType") == "HyperSlab"]:
                    data = items.value(item)
                    out[f"slab{i}"] = data
                    src = item[1]  # the HDF item the slab reads from: same type
                    plain = ET.Element(
                        "DataItem",
                        Dimensions=item.get("Dimensions"),
                        DataType=src.get("DataType"),
                        Precision=src.get("Precision"),
                        Format="HDF",
                    )
                    plain.text = f"{name}.h5:/slab{i}"
                    parent.insert(list(parent).index(item), plain)
                    parent.remove(item)
    finally:
        items.close()
    path = xmf.parent / f"{name}.xmf"
    tree.write(path)
    return path


def test_meshio_reads_every_frame(run):
    import meshio  # a test dependency (pyproject.toml): fail, don't skip, without it

    outdir, xmf = run
    a = h5md(outdir)
    n_frames, n, d = a["position"].shape

    # The file as written: meshio 5.3 has no HyperSlab items (it needs a Format
    # attribute on every DataItem and reads whole datasets only).
    with meshio.xdmf.TimeSeriesReader(xmf) as reader:
        try:
            points, cells = reader.read_points_cells()
            direct = True
        except KeyError as e:
            assert e.args == ("Format",), e
            direct = False
        if direct:  # a meshio that evaluates HyperSlab items: check it on the real file
            np.testing.assert_array_equal(points[:, :d], a["position"][0])

    for k in range(n_frames):
        path = meshio_variant(xmf, k, f"meshio_{k}")
        with meshio.xdmf.TimeSeriesReader(path) as reader:
            assert reader.num_steps == n_frames
            points, cells = reader.read_points_cells()
            # meshio returns XY as two columns; pad-tolerant in case it gives three
            assert points.shape[0] == n and points.shape[1] in (d, 3)
            np.testing.assert_array_equal(points[:, :d], a["position"][k])
            assert not points[:, d:].any()
            assert [c.type for c in cells] == ["vertex"]
            np.testing.assert_array_equal(cells[0].data.ravel(), np.arange(n))
            # grid j of this variant is frame (k + j) % T; the data of every
            # frame is read once (from the k = 0 variant), the points of each
            # frame from its own variant
            order = [(k + j) % n_frames for j in range(n_frames)]
            for j, frame in enumerate(order if k == 0 else order[:1]):
                t, point_data, cell_data = reader.read_data(j)
                assert t == a["time"][frame]
                assert cell_data == {}
                want = [f for f in ("velocity", "fracture_density", "fragment") if f in a["fields"]]
                assert sorted(point_data) == sorted(want + ["id", "mass", "species"])
                for name, value in point_data.items():
                    np.testing.assert_array_equal(value, frame_value(a, name, frame))


# ----------------------------------------------------------------------
# VTK (ParaView's XDMF reader), when installed
# ----------------------------------------------------------------------
def test_vtk_xdmf_reader_reads_the_file_as_written(run):
    xdmf2 = pytest.importorskip("vtkmodules.vtkIOXdmf2", reason="the vtk wheel is not installed")
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline as sddp

    outdir, xmf = run
    a = h5md(outdir)
    n_frames, n, d = a["position"].shape
    reader = xdmf2.vtkXdmfReader()
    reader.SetFileName(str(xmf))
    reader.UpdateInformation()
    times = reader.GetOutputInformation(0).Get(sddp.TIME_STEPS())
    np.testing.assert_array_equal(times, a["time"])
    for k, t in enumerate(times):
        reader.UpdateTimeStep(t)
        grid = reader.GetOutputDataObject(0)
        assert grid.GetNumberOfPoints() == n and grid.GetNumberOfCells() == n
        pts = vtk_to_numpy(grid.GetPoints().GetData())
        np.testing.assert_array_equal(pts[:, :d], a["position"][k])
        assert not pts[:, d:].any()
        pd = grid.GetPointData()
        names = [pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())]
        want = [f for f in ("velocity", "fracture_density", "fragment") if f in a["fields"]]
        assert sorted(names) == sorted(want + ["id", "mass", "species"])
        for name in names:
            value, ref = vtk_to_numpy(pd.GetArray(name)), frame_value(a, name, k)
            if name == "velocity":  # VTK vectors have 3 components; 2D gets z = 0
                assert not value[:, d:].any()
                value = value[:, :d]
            np.testing.assert_array_equal(value, ref)


# ----------------------------------------------------------------------
# Paths, atomic writes, errors
# ----------------------------------------------------------------------
def test_output_directory_can_be_moved(runs, tmp_path):
    moved = tmp_path / "elsewhere" / "renamed"
    shutil.copytree(runs["3d"], moved)
    write_xdmf(moved / "particles.h5")
    shutil.move(moved, tmp_path / "moved_again")
    xmf = tmp_path / "moved_again" / "particles.xmf"
    a = h5md(xmf.parent)
    items = Items(xmf)
    try:
        for k, grid in enumerate(frames(xmf)):
            geo = one_item(grid.find("Geometry"))
            np.testing.assert_array_equal(items.value(geo), a["position"][k])
    finally:
        items.close()


def test_xmf_elsewhere_names_the_h5_file_relative_to_itself(runs, tmp_path):
    h5 = runs["3d"] / "particles.h5"
    (tmp_path / "views").mkdir()
    xmf = write_xdmf(h5, tmp_path / "views" / "run.xmf")
    assert xmf == tmp_path / "views" / "run.xmf"
    hdf = ET.parse(xmf).getroot().iterfind(".//DataItem[@Format='HDF']")
    assert {el.text.split(":")[0] for el in hdf} == {os.path.relpath(h5, xmf.parent)}
    items = Items(xmf)
    try:
        grid = frames(xmf)[-1]
        a = h5md(runs["3d"])
        np.testing.assert_array_equal(
            items.value(one_item(grid.find("Geometry"))), a["position"][-1]
        )
    finally:
        items.close()


def fake_h5(path: Path, n=4, d=2, lengths=(3, 3, 3), ids=None, fields=tuple(FIELDS)) -> Path:
    """A hand-made file in the writer's layout; `lengths`: frames of each field."""
    with h5py.File(path, "w") as f:
        part = f.create_group("particles/all")
        for name, t in zip(fields, lengths, strict=False):
            g = part.create_group(name)
            tail = (n, d) if FIELDS[name][1] else (n,)
            g["value"] = np.random.default_rng(0).random((t,) + tail)
            g["time"] = np.arange(t) * 0.5
            g["step"] = np.arange(t, dtype=np.int64) * 10
        part["id"] = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
        part["mass"] = np.ones(n)
        part["species"] = np.zeros(n, dtype=np.int32)
    return path


def test_incomplete_last_frame_is_left_out(tmp_path):
    # the writer grows one field after the other: a file read in between has a
    # frame more in position than in velocity; the XML describes complete frames
    h5 = fake_h5(tmp_path / "particles.h5", lengths=(4, 3, 4))
    xmf = write_xdmf(h5)
    grids = frames(xmf)
    assert len(grids) == 3
    items = Items(xmf)  # checks each HDF item's Dimensions against the true shapes
    try:
        with h5py.File(h5, "r") as f:
            for k, grid in enumerate(grids):
                geo = one_item(grid.find("Geometry"))
                np.testing.assert_array_equal(items.value(geo), f[P]["position/value"][k])
                for att in grid.iterfind("Attribute"):
                    name = att.get("Name")
                    ref = f[P][name]["value"][k] if name in FIELDS else f[P][name][()]
                    np.testing.assert_array_equal(items.value(one_item(att)), ref)
    finally:
        items.close()
    with pytest.raises(ValueError, match="stored"):
        xdmf_text(4, 2, [0.0, 1.0], [0, 1], ["position"], stored={"position": 1})


def test_atomic_replace_and_no_partial_file_on_error(tmp_path):
    h5 = fake_h5(tmp_path / "particles.h5")
    xmf = tmp_path / "particles.xmf"
    xmf.write_text("old")
    write_xdmf(h5)
    assert xmf.read_text().startswith("<?xml") and len(frames(xmf)) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["particles.h5", "particles.xmf"]

    (tmp_path / "bad").mkdir()
    bad = fake_h5(tmp_path / "bad" / "particles.h5", ids=[0, 2, 1, 3])
    with pytest.raises(ValueError, match="not 0..N-1"):
        write_xdmf(bad)
    assert list(bad.parent.iterdir()) == [bad]
    with pytest.raises(FileNotFoundError):
        write_xdmf(tmp_path / "missing" / "particles.h5")


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="position"):
        write_xdmf(fake_h5(tmp_path / "v.h5", fields=("velocity",)))
    with pytest.raises(ValueError, match="position"):
        xdmf_text(4, 2, [0.0], [0], ["velocity"])
    with pytest.raises(ValueError, match="dim"):
        xdmf_text(4, 1, [0.0], [0], ["position"])
    with pytest.raises(ValueError, match="unknown"):
        xdmf_text(4, 2, [0.0], [0], ["position", "stress"])
    with pytest.raises(ValueError, match="steps"):
        xdmf_text(4, 2, [0.0, 1.0], [0], ["position"])
    with pytest.raises(ValueError, match=":"):
        xdmf_text(4, 2, [0.0], [0], ["position"], "c:/run/particles.h5")
    # no frame yet: a valid, empty temporal collection
    root = ET.fromstring(xdmf_text(4, 3, [], [], ["position"]))
    assert list(root.find("Domain/Grid")) == []


@pytest.mark.mpi
def test_the_run_itself_keeps_the_sidecar_current(tmp_path):
    """The writer rewrites particles.xmf after every frame, on 2 ranks too."""
    from conftest import run_mpi

    out = tmp_path / "out"
    r = run_mpi(
        2,
        [
            "-m",
            "pmpar",
            "run",
            str(ROOT / "jobs" / "punch.toml"),
            "-o",
            str(out),
            "--quiet",
            "--set",
            "lattice.spacing=0.005",
            "--set",
            "run.t_end=1e-4",
            "--set",
            "output.every=100",
        ],
    )
    assert r.returncode == 0, r.stderr[-2000:]
    written = (out / "particles.xmf").read_text()
    fresh = write_xdmf(out / "particles.h5", out / "fresh.xmf").read_text()
    assert written == fresh
    assert written.count('<Grid Name="step_') == len(h5md(out)["step"]) >= 3
