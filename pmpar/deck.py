"""TOML input deck -> validated, frozen dataclasses.

Every problem found is raised as :class:`pmpar.errors.DeckError` naming the
dotted key (``material[1].density``) and what is wrong with it. Every key is
documented in ``docs/deck.md``; an unknown key is an error (with a suggestion
for a likely misspelling), never silently ignored.

Lengths are in metres, masses in kg, times in s, pressures and moduli in Pa.
``r_t`` and ``r_c`` are in units of the lattice spacing ``r0``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DeckError
from .lattice import KINDS

LAWS = ("linear", "lj", "softening")
SHAPES = ("all", "box", "circle", "sphere", "cylinder")
AXES = {"x": 0, "y": 1, "z": 2}
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_\-]*")
#: largest body pmpar agrees to build (a guard against unit typos in lattice.spacing)
MAX_SITES = 10**11
#: per-particle fields an output frame can hold
FIELDS = ("position", "velocity", "fracture_density", "fragment")


# --------------------------------------------------------------------------
# small typed readers: each takes the table, its dotted name and the key
# --------------------------------------------------------------------------
def _check_keys(table: dict, where: str, allowed: set[str]) -> None:
    for k in table:
        if k not in allowed:
            close = difflib.get_close_matches(k, sorted(allowed), n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise DeckError(_join(where, k), f"unknown key{hint}")


def _join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _table(d: dict, where: str, key: str, required: bool = False) -> dict:
    if key not in d:
        if required:
            raise DeckError(_join(where, key), "missing section")
        return {}
    v = d[key]
    if not isinstance(v, dict):
        raise DeckError(_join(where, key), f"must be a table [{key}], got {type(v).__name__}")
    return v


def _tables(d: dict, where: str, key: str) -> list[dict]:
    if key not in d:
        return []
    v = d[key]
    if isinstance(v, dict):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
        raise DeckError(_join(where, key), f"must be an array of tables [[{key}]]")
    return v


def _float(d, where, key, default=None, *, required=False, gt=None, ge=None, lt=None):
    name = _join(where, key)
    if key not in d:
        if required:
            raise DeckError(name, "missing key")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise DeckError(name, f"must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise DeckError(name, f"must be finite, got {v!r}")
    if gt is not None and not v > gt:
        raise DeckError(name, f"must be > {gt:g}, got {v:g}")
    if ge is not None and not v >= ge:
        raise DeckError(name, f"must be >= {ge:g}, got {v:g}")
    if lt is not None and not v < lt:
        raise DeckError(name, f"must be < {lt:g}, got {v:g}")
    return v


def _int(d, where, key, default=None, *, required=False, ge=None, le=None):
    name = _join(where, key)
    if key not in d:
        if required:
            raise DeckError(name, "missing key")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise DeckError(name, f"must be an integer, got {v!r}")
    if ge is not None and v < ge:
        raise DeckError(name, f"must be >= {ge}, got {v}")
    if le is not None and v > le:
        raise DeckError(name, f"must be <= {le}, got {v}")
    return v


def _str(d, where, key, default=None, *, required=False, choices=None):
    name = _join(where, key)
    if key not in d:
        if required:
            raise DeckError(name, "missing key")
        return default
    v = d[key]
    if not isinstance(v, str):
        raise DeckError(name, f"must be a string, got {v!r}")
    if choices is not None and v not in choices:
        close = difflib.get_close_matches(v, choices, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise DeckError(name, f"must be one of {', '.join(map(repr, choices))}, got {v!r}{hint}")
    return v


def _vec(d, where, key, dim, default=None, *, required=False, positive=False):
    name = _join(where, key)
    if key not in d:
        if required:
            raise DeckError(name, "missing key")
        return default
    v = d[key]
    if not isinstance(v, list) or not all(
        isinstance(c, int | float) and not isinstance(c, bool) for c in v
    ):
        raise DeckError(name, f"must be a list of {dim} numbers, got {v!r}")
    if len(v) != dim:
        raise DeckError(name, f"must have {dim} components for a {dim}D lattice, got {len(v)}")
    if not all(math.isfinite(c) for c in v):
        raise DeckError(name, f"must be finite, got {v!r}")
    if positive and not all(c > 0 for c in v):
        raise DeckError(name, f"every component must be > 0, got {v!r}")
    return tuple(float(c) for c in v)


# --------------------------------------------------------------------------
# the deck
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class LatticeDeck:
    kind: str
    spacing: float  # r0 [m]
    size: tuple
    origin: tuple
    thickness: float  # [m], 2D only (3D: 0)
    periodic: tuple = ()  # periodic axes (0, 1, 2)

    @property
    def dim(self) -> int:
        return 2 if self.kind == "triangular" else 3


@dataclass(frozen=True)
class MaterialDeck:
    """One material. Force-law constants as given (``None`` = not given)."""

    name: str
    density: float
    law: str
    E: float | None = None
    S0: float | None = None
    p: float | None = None
    q: float | None = None
    G: float | None = None
    H: float | None = None
    r_t: float | None = None  # units of r0
    r_c: float | None = None  # units of r0
    r_p: float | None = None  # units of r0 (softening: the peak)


@dataclass(frozen=True)
class Shape:
    """A region of space: ``all``, axis-aligned ``box``, ``circle`` (2D), ``sphere`` or
    ``cylinder`` (3D: infinite along ``axis``), or the outside of one (``outside``)."""

    kind: str
    min: tuple | None = None
    max: tuple | None = None
    center: tuple | None = None
    radius: float | None = None
    axis: int | None = None  # cylinder: 0, 1 or 2
    outside: bool = False  # the complement (the boundary stays inside the shape)

    def contains(self, x: np.ndarray) -> np.ndarray:
        """Boolean mask of the points ``x`` (n, dim) inside the shape (boundary included;
        with ``outside``, strictly outside it)."""
        if self.kind == "all":
            return np.ones(len(x), dtype=bool)
        if self.kind == "box":
            inside = np.all((x >= np.asarray(self.min)) & (x <= np.asarray(self.max)), axis=1)
        else:
            d = x - np.asarray(self.center)
            if self.kind == "cylinder":
                d = np.delete(d, self.axis, axis=1)
            inside = np.einsum("ij,ij->i", d, d) <= self.radius**2
        return ~inside if self.outside else inside


@dataclass(frozen=True)
class RegionDeck:
    material: str  # a material name or "void"
    shape: Shape


@dataclass(frozen=True)
class BoundaryDeck:
    kind: str  # "fixed" | "velocity"
    shape: Shape
    velocity: tuple  # [m/s]


@dataclass(frozen=True)
class VelocityRegion:
    shape: Shape
    velocity: tuple


@dataclass(frozen=True)
class InitialDeck:
    velocity: tuple
    random_velocity: float
    seed: int
    regions: tuple = ()


@dataclass(frozen=True)
class RunDeck:
    t_end: float | None
    steps: int | None
    dt: float | str  # seconds or "auto"
    dt_safety: float
    thermo_every: int
    damping: float = 0.0  # mass-proportional viscous damping alpha [1/s] (0: none)
    dt_from: str = "lattice"  # the limit dt = "auto" follows: "lattice" or "body"


@dataclass(frozen=True)
class OutputDeck:
    every: int  # steps between snapshots (0: first and last frame only)
    fields: tuple  # per-particle fields written each frame
    checkpoint_every: int  # steps between checkpoints (0: none by step count)
    checkpoint_minutes: float  # wall-clock minutes between checkpoints (0: none by time)


@dataclass(frozen=True)
class ContactDeck:
    enabled: bool  # repulsion between unbonded particles
    distance: float  # contact distance, units of r0
    stiffness: float  # factor on the pair law's S0
    friction: float = 0.0  # Coulomb friction coefficient mu (0: none; pmpar.friction)
    #: viscous regularisation rate gamma_t in units of the contact's sqrt(k / m_eff)
    friction_rate: float = 0.25


@dataclass(frozen=True)
class DecompositionDeck:
    axis: str  # "auto" | "x" | "y" | "z"
    skin: float  # units of r0
    rebalance: float = 1.25  # re-place cuts when max/mean particles per rank exceeds it (0: never)


FACES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")
LOADS = ("blast", "indenter", "support")


@dataclass(frozen=True)
class BlastDeck:
    """Eq. 21 pressure on an exposed face."""

    kind: str  # "blast"
    face: str  # "xmin" ... "zmax"
    P0: float  # peak pressure [Pa]
    td: float  # duration [s]
    negative_phase: bool  # keep Eq. 21's negative pressure after td
    shape: Shape  # limits the loaded part of the face (initial positions)
    name: str
    depth: float = 0.0  # spread a line's force over particles this deep behind its front [r0]


@dataclass(frozen=True)
class RigidDeck:
    """A rigid indenter (moves under the reaction) or a fixed support."""

    kind: str  # "indenter" | "support"
    shape: str  # "circle" (2D), "sphere" | "cylinder" (3D)
    radius: float  # [m]
    position: tuple  # centre [m] (a point on the axis for a cylinder)
    velocity: tuple  # [m/s] (indenter only)
    mass: float  # [kg] (indenter only; 2D: per lattice.thickness of the slice)
    stiffness: float | None  # contact K in F = K delta^2 [N/m^2]; None = from the materials
    axis: str  # cylinder axis
    name: str


@dataclass(frozen=True)
class ProbeDeck:
    name: str
    point: tuple  # [m]; the particle nearest to it at t = 0 is followed
    radius: float | None = None  # [m]: the mean of the structure's particles within it instead


@dataclass(frozen=True)
class MonitorDeck:
    kind: str  # "debris"
    name: str
    axis: str  # normal of the plane
    position: float | None  # plane coordinate [m]; None: behind the structure's surface
    side: str  # "above" (coordinate > position) | "below"
    materials: tuple = ()  # count only these materials (empty: all)


@dataclass(frozen=True)
class Deck:
    lattice: LatticeDeck
    materials: tuple
    regions: tuple
    boundaries: tuple
    initial: InitialDeck
    run: RunDeck
    output: OutputDeck
    decomposition: DecompositionDeck
    loads: tuple = ()
    probes: tuple = ()
    monitors: tuple = ()
    contact: ContactDeck = ContactDeck(True, 1.0, 1.0)
    raw: dict = field(repr=False, compare=False, default_factory=dict)
    source: str = field(repr=False, compare=False, default="")
    sets: tuple = field(repr=False, compare=False, default=())

    def effective_json(self) -> str:
        """The deck after ``--set`` overrides, as canonical JSON (recorded in the results)."""
        return json.dumps(self.raw, sort_keys=True, default=str)

    @property
    def dim(self) -> int:
        return self.lattice.dim

    def material_index(self, name: str) -> int:
        for i, m in enumerate(self.materials):
            if m.name == name:
                return i
        raise KeyError(name)


_TOP = {
    "lattice", "material", "region", "boundary", "initial", "run", "output", "decomposition",
    "load", "probe", "monitor", "contact",
}  # fmt: skip
_NAMED = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


#: names whose series would collide with the standard ones (pmpar.io.series)
_RESERVED = {
    "kinetic", "potential", "contact", "contact_energy", "total", "broken", "broken_energy",
    "external", "external_work", "boundary", "boundary_work", "balance", "broken_bonds",
    "damping", "damping_work", "friction", "friction_work",
    "fragments", "largest_fragment_mass", "fragment_masses",
}  # fmt: skip


def _name(t, where, default):
    n = _str(t, where, "name", default)
    if not _NAMED.fullmatch(n):
        raise DeckError(_join(where, "name"), f"must be letters, digits and '_', got {n!r}")
    if n in _RESERVED:
        raise DeckError(_join(where, "name"), f"{n!r} is the name of a standard series")
    return n


def _load(t: dict, where: str, dim: int, i: int):
    kind = _str(t, where, "kind", required=True, choices=LOADS)
    if kind == "blast":
        _check_keys(
            t, where, _SHAPE_KEYS | {"kind", "face", "P0", "td", "negative_phase", "name", "depth"}
        )
        face = _str(t, where, "face", required=True, choices=FACES[: 2 * dim])
        neg = t.get("negative_phase", True)
        if not isinstance(neg, bool):
            raise DeckError(_join(where, "negative_phase"), f"must be true or false, got {neg!r}")
        return BlastDeck(
            kind, face, _float(t, where, "P0", required=True),
            _float(t, where, "td", required=True, gt=0.0), neg,
            _shape({k: v for k, v in t.items() if k in _SHAPE_KEYS}, where, dim, set()),
            _name(t, where, f"blast{i}"), _float(t, where, "depth", 0.0, ge=0.0),
        )  # fmt: skip
    keys = {"kind", "shape", "radius", "position", "stiffness", "axis", "name"}
    if kind == "indenter":
        keys |= {"velocity", "mass"}
    _check_keys(t, where, keys)
    shapes = ("circle",) if dim == 2 else ("sphere", "cylinder")
    shape = _str(t, where, "shape", shapes[0], choices=shapes)
    axis = _str(t, where, "axis", "z", choices=("x", "y", "z"))
    if "axis" in t and shape != "cylinder":
        raise DeckError(_join(where, "axis"), f"only for shape 'cylinder', not {shape!r}")
    return RigidDeck(
        kind, shape, _float(t, where, "radius", required=True, gt=0.0),
        _vec(t, where, "position", dim, required=True),
        _vec(t, where, "velocity", dim, (0.0,) * dim, required=kind == "indenter"),
        _float(t, where, "mass", 0.0, required=kind == "indenter", gt=0.0),
        _float(t, where, "stiffness", None, gt=0.0), axis, _name(t, where, f"{kind}{i}"),
    )  # fmt: skip


_SHAPE_KEYS = {"shape", "min", "max", "center", "radius", "axis", "outside"}
_EXCLUSIVE = {"steps": "t_end", "t_end": "steps"}


def _shape(t: dict, where: str, dim: int, extra: set[str]) -> Shape:
    _check_keys(t, where, _SHAPE_KEYS | extra)
    kind = _str(t, where, "shape", "all", choices=SHAPES)
    if kind == "circle" and dim != 2:
        raise DeckError(_join(where, "shape"), "'circle' is for 2D lattices; use 'sphere' in 3D")
    if kind in ("sphere", "cylinder") and dim != 3:
        raise DeckError(_join(where, "shape"), f"{kind!r} is for 3D lattices; use 'circle' in 2D")
    used = {
        "all": set(),
        "box": {"min", "max", "outside"},
        "circle": {"center", "radius", "outside"},
        "sphere": {"center", "radius", "outside"},
        "cylinder": {"center", "radius", "axis", "outside"},
    }[kind]
    for k in ("min", "max", "center", "radius", "axis", "outside"):
        if k in t and k not in used:
            raise DeckError(_join(where, k), f"not used by shape {kind!r}")
    outside = t.get("outside", False)
    if not isinstance(outside, bool):
        raise DeckError(_join(where, "outside"), f"must be true or false, got {outside!r}")
    if kind == "box":
        lo = _vec(t, where, "min", dim, required=True)
        hi = _vec(t, where, "max", dim, required=True)
        if not all(a <= b for a, b in zip(lo, hi, strict=True)):
            raise DeckError(_join(where, "max"), f"must be >= min in every component, got {hi}")
        return Shape("box", min=lo, max=hi, outside=outside)
    if kind in ("circle", "sphere", "cylinder"):
        c = _vec(t, where, "center", dim, required=True)
        r = _float(t, where, "radius", required=True, gt=0.0)
        axis = None
        if kind == "cylinder":
            axis = "xyz".index(_str(t, where, "axis", "z", choices=("x", "y", "z")))
        return Shape(kind, center=c, radius=r, axis=axis, outside=outside)
    return Shape("all")


def _material(t: dict, where: str) -> MaterialDeck:
    _check_keys(
        t, where, {"name", "density", "law", "E", "S0", "p", "q", "G", "H", "r_t", "r_c", "r_p"}
    )
    name = _str(t, where, "name", required=True)
    if not _NAME.fullmatch(name):
        raise DeckError(
            _join(where, "name"),
            f"must be letters, digits, '_' or '-' (starting with a letter), got {name!r}",
        )
    if name == "void":
        raise DeckError(_join(where, "name"), "'void' is reserved (it removes particles)")
    density = _float(t, where, "density", required=True, gt=0.0)
    law = _str(t, where, "law", required=True, choices=LAWS)
    vals = {k: _float(t, where, k, gt=0.0) for k in ("E", "S0", "G", "H")}
    p = _float(t, where, "p", ge=1.0)
    q = _float(t, where, "q", gt=0.0)
    r_t = _float(t, where, "r_t")
    r_c = _float(t, where, "r_c")
    r_p = _float(t, where, "r_p")
    if r_p is not None and law != "softening":
        raise DeckError(_join(where, "r_p"), f"only for law 'softening', not {law!r}")
    if r_t is not None and not r_t > 1.0:
        raise DeckError(_join(where, "r_t"), f"must be > 1 (units of r0), got {r_t:g}")
    if r_c is not None and not 0.0 <= r_c < 1.0:
        raise DeckError(_join(where, "r_c"), f"must be in [0, 1) (units of r0), got {r_c:g}")
    if law in ("linear", "softening"):
        for k in ("p", "q", "G", "H"):
            if k in t:
                raise DeckError(_join(where, k), f"not used by law {law!r} (Eq. 15)")
        if (vals["E"] is None) == (vals["S0"] is None):
            raise DeckError(_join(where, "E"), f"law {law!r} needs exactly one of E or S0")
        if r_t is None:
            raise DeckError(
                _join(where, "r_t"), f"missing key (law {law!r} needs a tension failure position)"
            )
        if law == "softening" and r_p is None:
            raise DeckError(
                _join(where, "r_p"), "missing key (law 'softening' needs its peak, 1 < r_p < r_t)"
            )
        if law == "softening" and not 1.0 < r_p < r_t:
            raise DeckError(
                _join(where, "r_p"),
                f"must be > 1 and < r_t = {r_t:g} (units of r0), got {r_p:g}",
            )
    else:
        if p is None or q is None:
            raise DeckError(
                _join(where, "p" if p is None else "q"), "missing key (law 'lj' needs p and q)"
            )
        if not q > p:
            raise DeckError(
                _join(where, "q"), f"must be > p (Eq. 1 needs q > p >= 1), got p={p:g}, q={q:g}"
            )
        if "S0" in t:
            raise DeckError(_join(where, "S0"), "not used by law 'lj': give E, or G and H")
        has_gh = (vals["G"] is not None, vals["H"] is not None)
        if has_gh[0] != has_gh[1]:
            raise DeckError(_join(where, "H" if has_gh[0] else "G"), "G and H go together")
        if has_gh[0] == (vals["E"] is not None):
            raise DeckError(_join(where, "E"), "law 'lj' needs exactly one of E, or G and H")
    return MaterialDeck(
        name=name, density=density, law=law, p=p, q=q, r_t=r_t, r_c=r_c, r_p=r_p, **vals
    )


def _periodic(lt, dim, kind, spacing, size, origin, thickness) -> tuple:
    """``lattice.periodic``: axis names -> sorted axis indices, commensurate with the lattice."""
    where = "lattice.periodic"
    names = lt.get("periodic", [])
    axes = "xyz"[:dim]
    if not isinstance(names, list) or not all(isinstance(a, str) for a in names):
        raise DeckError(where, f'must be a list of axis names such as ["z"], got {names!r}')
    for a in names:
        if a not in axes:
            raise DeckError(
                where, f"unknown axis {a!r} for a {dim}D lattice (choose from {list(axes)})"
            )
    if len(set(names)) != len(names):
        raise DeckError(where, f"an axis is named twice in {names!r}")
    if len(names) == dim:
        raise DeckError(
            where, "every axis is periodic; at least one must not be (the slabs are cut along it)"
        )
    periodic = tuple(sorted(axes.index(a) for a in names))
    from .lattice import Lattice

    lat = Lattice(kind, spacing, size, origin, thickness, periodic)
    for a in periodic:
        err = lat.period_error(a)
        if err:
            raise DeckError(f"lattice.size[{a}]", err + f" (lattice.periodic has {axes[a]!r})")
    return periodic


def parse(raw: dict, source: str = "") -> Deck:
    """Validate a deck already read from TOML into a dict."""
    _check_keys(raw, "", _TOP)
    lt = _table(raw, "", "lattice", required=True)
    _check_keys(lt, "lattice", {"kind", "spacing", "size", "origin", "thickness", "periodic"})
    kind = _str(lt, "lattice", "kind", required=True, choices=KINDS)
    dim = 2 if kind == "triangular" else 3
    spacing = _float(lt, "lattice", "spacing", required=True, gt=0.0)
    size = _vec(lt, "lattice", "size", dim, required=True, positive=True)
    origin = _vec(lt, "lattice", "origin", dim, default=(0.0,) * dim)
    if dim == 3 and "thickness" in lt:
        raise DeckError("lattice.thickness", "only for 2D lattices (an FCC body has its own depth)")
    thickness = _float(lt, "lattice", "thickness", spacing if dim == 2 else 0.0, gt=0.0)
    periodic = _periodic(lt, dim, kind, spacing, size, origin, thickness)
    lattice = LatticeDeck(kind, spacing, size, origin, thickness, periodic)
    sites = math.prod(s / spacing + 1 for s in size) * (
        2 / math.sqrt(3) if dim == 2 else math.sqrt(2)
    )
    if sites > MAX_SITES:
        raise DeckError(
            "lattice.spacing",
            f"{spacing:g} m in a box of {list(size)} m gives ~{sites:.2g} lattice sites "
            f"(more than {MAX_SITES:.0e}): check the units (metres)",
        )

    mts = _tables(raw, "", "material")
    if not mts:
        raise DeckError("material", "missing section (at least one [[material]])")
    materials = tuple(_material(t, f"material[{i}]") for i, t in enumerate(mts))
    names = [m.name for m in materials]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise DeckError(f"material[{i}].name", f"duplicate material name {n!r}")

    regions = []
    for i, t in enumerate(_tables(raw, "", "region")):
        w = f"region[{i}]"
        _check_keys(t, w, _SHAPE_KEYS | {"material"})
        mat = _str(t, w, "material", required=True)
        if mat != "void" and mat not in names:
            close = difflib.get_close_matches(mat, names, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise DeckError(_join(w, "material"), f"unknown material {mat!r}{hint}")
        regions.append(RegionDeck(mat, _shape(t, w, dim, {"material"})))
    if not regions:
        if len(materials) > 1:
            raise DeckError(
                "region", "missing section: with several materials, say where each one is"
            )
        regions.append(RegionDeck(materials[0].name, Shape("all")))

    boundaries = []
    for i, t in enumerate(_tables(raw, "", "boundary")):
        w = f"boundary[{i}]"
        _check_keys(t, w, _SHAPE_KEYS | {"kind", "velocity"})
        bk = _str(t, w, "kind", required=True, choices=("fixed", "velocity"))
        if bk == "velocity":
            vel = _vec(t, w, "velocity", dim, required=True)
        else:
            if "velocity" in t:
                raise DeckError(
                    _join(w, "velocity"), "not used by kind 'fixed' (velocity held at zero)"
                )
            vel = (0.0,) * dim
        boundaries.append(BoundaryDeck(bk, _shape(t, w, dim, {"kind", "velocity"}), vel))

    it = _table(raw, "", "initial")
    _check_keys(it, "initial", {"velocity", "random_velocity", "seed", "region"})
    vregions = []
    for i, t in enumerate(_tables(it, "initial", "region")):
        w = f"initial.region[{i}]"
        _check_keys(t, w, _SHAPE_KEYS | {"velocity"})
        vregions.append(
            VelocityRegion(
                _shape(t, w, dim, {"velocity"}), _vec(t, w, "velocity", dim, required=True)
            )
        )
    initial = InitialDeck(
        velocity=_vec(it, "initial", "velocity", dim, default=(0.0,) * dim),
        random_velocity=_float(it, "initial", "random_velocity", 0.0, ge=0.0),
        seed=_int(it, "initial", "seed", 1, ge=0, le=2**63 - 1),
        regions=tuple(vregions),
    )

    rt = _table(raw, "", "run", required=True)
    _check_keys(
        rt, "run", {"t_end", "steps", "dt", "dt_safety", "thermo_every", "damping", "dt_from"}
    )
    t_end = _float(rt, "run", "t_end", gt=0.0)
    steps = _int(rt, "run", "steps", ge=0)
    if (t_end is None) == (steps is None):
        raise DeckError("run.t_end", "give exactly one of run.t_end or run.steps")
    dt = rt.get("dt", "auto")
    if isinstance(dt, str):
        if dt != "auto":
            raise DeckError("run.dt", f'must be "auto" or a time step in seconds, got {dt!r}')
    else:
        dt = _float(rt, "run", "dt", gt=0.0)
    dt_safety = _float(rt, "run", "dt_safety", 0.5, gt=0.0)
    if dt_safety > 1.0:
        raise DeckError(
            "run.dt_safety",
            f"must be in (0, 1] (fraction of the stability limit), got {dt_safety:g}",
        )
    damping = _float(rt, "run", "damping", 0.0)
    if damping < 0.0:
        raise DeckError(
            "run.damping",
            f"must be >= 0 (the rate alpha of f = -m alpha v, 1/s), got {damping:g}",
        )
    dt_from = _str(rt, "run", "dt_from", "lattice", choices=("lattice", "body"))
    run = RunDeck(
        t_end, steps, dt, dt_safety, _int(rt, "run", "thermo_every", 100, ge=1), damping, dt_from
    )

    ot = _table(raw, "", "output")
    _check_keys(ot, "output", {"every", "fields", "checkpoint_every", "checkpoint_minutes"})
    fields = ot.get("fields", list(FIELDS))
    if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
        raise DeckError("output.fields", f"must be a list of field names, got {fields!r}")
    for f in fields:
        if f not in FIELDS:
            close = difflib.get_close_matches(f, FIELDS, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise DeckError(
                "output.fields", f"unknown field {f!r}{hint}; known: {', '.join(FIELDS)}"
            )
    output = OutputDeck(
        every=_int(ot, "output", "every", 100, ge=0),
        fields=tuple(dict.fromkeys(fields)),
        checkpoint_every=_int(ot, "output", "checkpoint_every", 0, ge=0),
        checkpoint_minutes=_float(ot, "output", "checkpoint_minutes", 0.0, ge=0.0),
    )

    dc = _table(raw, "", "decomposition")
    _check_keys(dc, "decomposition", {"axis", "skin", "rebalance"})
    axis = _str(dc, "decomposition", "axis", "auto", choices=("auto", "x", "y", "z")[: dim + 1])
    if axis != "auto" and "xyz".index(axis) in lattice.periodic:
        raise DeckError(
            "decomposition.axis",
            f"{axis!r} is periodic (lattice.periodic); slabs are cut along a non-periodic axis "
            '(or use "auto")',
        )
    skin = _float(dc, "decomposition", "skin", 0.3, gt=0.0)
    rebalance = _float(dc, "decomposition", "rebalance", 1.25, ge=0.0)
    if 0.0 < rebalance <= 1.0:
        raise DeckError(
            "decomposition.rebalance",
            f"must be 0 (never) or > 1 (max/mean particles per rank), got {rebalance:g}",
        )
    loads = tuple(_load(t, f"load[{i}]", dim, i) for i, t in enumerate(_tables(raw, "", "load")))
    for i, ld in enumerate(loads):
        if ld.kind == "blast" and "xyz".index(ld.face[0]) in lattice.periodic:
            raise DeckError(
                f"load[{i}].face",
                f"{ld.face!r} is normal to a periodic axis (lattice.periodic): a periodic body "
                "has no face there; load a face along a non-periodic axis",
            )
    probes = []
    for i, t in enumerate(_tables(raw, "", "probe")):
        w = f"probe[{i}]"
        _check_keys(t, w, {"name", "point", "radius"})
        probes.append(
            ProbeDeck(
                _name(t, w, f"probe{i}"), _vec(t, w, "point", dim, required=True),
                _float(t, w, "radius", None, gt=0.0),
            )
        )  # fmt: skip
    monitors = []
    for i, t in enumerate(_tables(raw, "", "monitor")):
        w = f"monitor[{i}]"
        _check_keys(t, w, {"kind", "name", "axis", "position", "side", "materials"})
        _str(t, w, "kind", required=True, choices=("debris",))
        mats = t.get("materials", [])
        if not isinstance(mats, list) or not all(isinstance(m, str) for m in mats):
            raise DeckError(f"{w}.materials", f"must be a list of material names, got {mats!r}")
        for m in mats:
            if m not in names:
                raise DeckError(f"{w}.materials", f"unknown material {m!r}")
        monitors.append(
            MonitorDeck(
                "debris", _name(t, w, f"debris{i}"),
                _str(t, w, "axis", required=True, choices=("x", "y", "z")[:dim]),
                _float(t, w, "position", None),
                _str(t, w, "side", "above", choices=("above", "below")),
                tuple(mats),
            )
        )  # fmt: skip
    for i, mo in enumerate(monitors):
        if "xyz".index(mo.axis) in lattice.periodic:
            raise DeckError(
                f"monitor[{i}].axis",
                f"{mo.axis!r} is periodic (lattice.periodic): there is no 'beyond' along it",
            )
    ct = _table(raw, "", "contact")
    _check_keys(ct, "contact", {"enabled", "distance", "stiffness", "friction", "friction_rate"})
    enabled = ct.get("enabled", True)
    if not isinstance(enabled, bool):
        raise DeckError("contact.enabled", f"must be true or false, got {enabled!r}")
    friction = _float(ct, "contact", "friction", 0.0)
    if friction < 0.0:
        raise DeckError(
            "contact.friction",
            f"must be >= 0 (the Coulomb coefficient mu of |F_t| <= mu |F_n|), got {friction:g}",
        )
    rate = _float(ct, "contact", "friction_rate", 0.25)
    if not rate > 0.0:
        raise DeckError(
            "contact.friction_rate",
            f"must be > 0 (gamma_t in units of the contact's sqrt(k / m_eff)), got {rate:g}",
        )
    contact = ContactDeck(
        enabled,
        _float(ct, "contact", "distance", 1.0, gt=0.0),
        _float(ct, "contact", "stiffness", 1.0, gt=0.0),
        friction,
        rate,
    )
    if contact.distance > 1.0 + 1e-12:
        raise DeckError(
            "contact.distance",
            f"must be <= 1 (units of r0; nearest neighbours are bonded), got {contact.distance:g}",
        )
    names = [x.name for x in loads] + [x.name for x in probes] + [x.name for x in monitors]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise DeckError("probe", f"two loads, probes or monitors are named {n!r}")
    return Deck(
        lattice,
        materials,
        tuple(regions),
        tuple(boundaries),
        initial,
        run,
        output,
        DecompositionDeck(axis, skin, rebalance),
        loads=loads,
        probes=tuple(probes),
        monitors=tuple(monitors),
        contact=contact,
        raw=raw,
        source=source,
    )


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare string


def apply_set(raw: dict, assignment: str) -> None:
    """Apply one ``--set section.key=value`` (``material.1.E=3e10`` for arrays) in place."""
    if "=" not in assignment:
        raise DeckError(assignment, "--set needs section.key=value")
    path, text = assignment.split("=", 1)
    parts = path.strip().replace("[", ".").replace("]", "").split(".")
    if len(parts) < 2 or not all(parts):
        raise DeckError(path, "--set needs section.key=value")
    node: Any = raw
    for i, p in enumerate(parts[:-1]):
        if isinstance(node, list):
            if not p.isdigit() or int(p) >= len(node):
                raise DeckError(".".join(parts[: i + 1]), "no such array entry")
            node = node[int(p)]
        elif isinstance(node, dict):
            if p not in node:
                if i + 1 < len(parts) - 1 and parts[i + 1].isdigit():
                    raise DeckError(".".join(parts[: i + 1]), "no such array in the deck")
                node[p] = {}
            node = node[p]
            if isinstance(node, list) and i + 1 == len(parts) - 1:
                raise DeckError(
                    ".".join(parts[: i + 1]), "is an array: give an index, e.g. material.0.E"
                )
        else:
            raise DeckError(".".join(parts[: i + 1]), "is not a table")
    if not isinstance(node, dict):
        raise DeckError(path, "is not a table entry")
    node[parts[-1]] = _parse_value(text.strip())
    # run.steps and run.t_end exclude each other: setting one replaces the other
    if parts[0] == "run" and len(parts) == 2 and parts[1] in _EXCLUSIVE:
        node.pop(_EXCLUSIVE[parts[1]], None)


def load(path: str | Path, sets: list[str] | tuple = ()) -> Deck:
    """Read, override (``--set``) and validate a deck file."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise DeckError(str(path), "deck file not found") from None
    except UnicodeDecodeError as e:
        raise DeckError(
            str(path), f"deck is not UTF-8 text ({e.reason} at byte {e.start})"
        ) from None
    except OSError as e:
        raise DeckError(str(path), f"cannot read deck: {e.strerror}") from None
    return loads(text, sets, name=str(path))


def loads(text: str, sets: list[str] | tuple = (), name: str = "<deck>") -> Deck:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DeckError(name, f"TOML syntax error: {e}") from None
    for s in sets:
        apply_set(raw, s)
    d = parse(raw, source=text)
    return dataclasses.replace(d, sets=tuple(sets))
