"""``pmpar lab --fit``: law constants from target values, by root finding on lab runs.

Targets (``--fit KEY=VALUE``, SI units):

``E``
    Young's modulus of the tension test along the lab axis [Pa]. Every
    constant that sets the law's stiffness (``E`` or ``S0``; ``G`` and ``H``
    together) is scaled by one factor: forces scale with it at every length,
    so the lab's stresses do too and one run fixes it (the verification run
    checks it).
``f_t``
    Peak stress of the tension test [Pa], found by the secant method on
    ``r_t - 1`` (the peak grows with the failure strain; each evaluation is a
    lab run).
``f_c``
    Peak stress of the compression test [Pa], by the secant method on ``1 -
    r_c``. A compressed central-force lattice can also fail without crushing
    a bond (bonds across the load stretch to ``r_t``); a run with bonds that
    never crush (``r_c = 0``) gives the largest compressive strength the law
    reaches with that ``r_t``, and a target above it is refused with that
    value and the ratio ``f_c / f_t`` it means.

The fit order is E, then f_t, then f_c (each leaves the earlier ones as they
are: the stiffness scale does not change the failure strains, and ``r_c``
does not act in tension). ``G_f`` (fracture energy) is refused: no law built
has a constant for it (the brittle laws' fracture energy follows from
``S0`` and ``r_t``; docs/lab.md).
"""

from __future__ import annotations

import dataclasses
import math

from .lab import LabError, Spec, _material_table, run

#: known targets and what they are
TARGETS = {
    "E": "Young's modulus of the tension test [Pa]",
    "f_t": "peak stress of the tension test [Pa]",
    "f_c": "peak stress of the compression test [Pa]",
}
#: relative tolerance of the root finding, and the most lab runs per target
TOL = 0.005
MAX_RUNS = 8


def parse_targets(items: list[str]) -> dict:
    """``["E=3e10", "f_t=3e6"]`` -> ``{"E": 3e10, "f_t": 3e6}`` (errors name ``--fit``)."""
    out = {}
    for it in items:
        key, _, val = it.partition("=")
        key = key.strip()
        if key == "G_f":
            raise LabError(
                "--fit G_f: no law built has a free constant for the fracture energy (the "
                "linear and LJ laws are brittle: it follows from S0 and r_t; a softening law "
                "is not built yet); measure it with --test notched"
            )
        if key not in TARGETS:
            raise LabError(f"--fit: unknown target {key!r}; known: {', '.join(TARGETS)}")
        try:
            v = float(val)
        except ValueError:
            raise LabError(f"--fit {key}: needs KEY=VALUE with a number, got {it!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise LabError(f"--fit {key}: must be a number > 0, got {val}")
        if key in out:
            raise LabError(f"--fit {key}: given twice")
        out[key] = v
    if not out:
        raise LabError("--fit: give at least one target, e.g. --fit E=30e9")
    return out


def _secant(f, x1: float, target: float, key: str, what: str, log):
    """Solve ``f(x) = target`` for ``0 < x <= 0.5`` from the guess ``x1``.

    The second point is the proportional step ``x1 target / f(x1)`` (stresses
    grow about in proportion to failure strains), then secant steps.
    Returns ``(x, f(x), lab runs)``.
    """
    x0 = y0 = None
    y1 = f(x1)
    runs = 1
    while True:
        if log:
            log(f"  fit {key}: {what} = {x1:.6g} -> {y1:.5g} Pa (target {target:.5g} Pa)")
        if abs(y1 / target - 1.0) <= TOL:
            return x1, y1, runs
        if runs >= MAX_RUNS:
            raise LabError(
                f"--fit {key}: no {100 * TOL:g} % match after {runs} lab runs (last {what} = "
                f"{x1:.6g} gave {y1:.4g} Pa for {target:.4g} Pa)"
            )
        if x0 is None:
            x2 = x1 * target / y1
        elif y1 == y0:
            raise LabError(
                f"--fit {key}: {y1:.4g} Pa whatever the {what} ({x0:.4g}, {x1:.4g}): the law "
                f"cannot reach {target:.4g} Pa this way"
            )
        else:
            x2 = x1 + (target - y1) * (x1 - x0) / (y1 - y0)
        if not x2 > 0:
            x2 = 0.5 * x1
        if x2 > 0.5:
            raise LabError(
                f"--fit {key}: {target:.4g} Pa needs a {what} beyond 0.5 (the search asks for "
                f"{x2:.3g}; {what} = {x1:.4g} gave {y1:.4g} Pa): out of this law's reach"
            )
        x0, y0, x1 = x1, y1, x2
        y1 = f(x1)
        runs += 1


def fit(spec: Spec, targets: dict, comm, log=None) -> dict:
    """Fit the constants of ``spec``'s material to ``targets`` (collective); see module doc."""
    mat = next(m for m in spec.deck.materials if m.name == spec.material)
    table = _material_table(mat)
    stiff = [k for k in ("E", "S0", "G", "H") if k in table]

    def lab(test, **kw):
        sp = dataclasses.replace(spec, test=test, table=dict(table), **kw)
        return run(sp, comm, log=None)

    def say(text):
        if log:
            log(text)

    runs = 0
    first = lab("tension", strain=None)
    runs += 1
    e_t = first["specimen"]["eps_ref"]  # r_t - 1 of the law (its default for LJ)
    table.setdefault("r_t", 1.0 + e_t)
    scale = 1.0
    if "E" in targets:
        scale = targets["E"] / first["E"]
        for k in stiff:
            table[k] *= scale
        say(f"  fit E: stiffness x {scale:.6g} ({', '.join(stiff)})")
    if "f_t" in targets:

        def peak_t(x):
            table["r_t"] = 1.0 + x
            return lab("tension", strain=None)["peak_stress"]

        x1 = e_t * targets["f_t"] / (first["peak_stress"] * scale)  # proportional
        x, _, n = _secant(peak_t, x1, targets["f_t"], "f_t", "r_t - 1", say)
        table["r_t"] = 1.0 + x
        runs += n
    ceiling = None
    if "f_c" in targets:
        # the strongest the law gets in compression: bonds that never crush
        r_c0 = table.pop("r_c", None)
        span = min(0.45, 40.0 * (table["r_t"] - 1.0))
        top = lab("compression", strain=span)
        runs += 1
        ceiling = top["peak_stress"]
        if top["fractured"] and targets["f_c"] > ceiling * (1 + TOL):
            raise LabError(
                f"--fit f_c: this law reaches at most {ceiling:.4g} Pa in compression with its "
                f"r_t = {table['r_t']:.8g} (bonds that never crush; it fails by bonds across "
                f"the load reaching r_t), f_c/f_t = {ceiling / _ft(targets, first, scale):.3g}; "
                f"the target {targets['f_c']:.4g} Pa is "
                f"{100 * (targets['f_c'] / ceiling - 1):.0f} % above it"
            )

        def peak_c(x):
            table["r_c"] = 1.0 - x
            return lab("compression", strain=min(0.45, 2.5 * x))["peak_stress"]

        # a bond crushes at about the axial strain: start where E eps reaches the target
        x1 = targets["f_c"] / (first["E"] * scale)
        if r_c0 is not None:
            say(f"  fit f_c: the deck's r_c = {r_c0:.8g} is replaced")
        x, _, n = _secant(peak_c, x1, targets["f_c"], "f_c", "1 - r_c", say)
        table["r_c"] = 1.0 - x
        runs += n
    # the verification runs, with the constants as they will be printed
    final = lab("tension", strain=None)
    measured = {"E": final["E"], "f_t": final["peak_stress"]}
    runs += 1
    if "f_c" in targets:
        comp = lab("compression", strain=min(0.45, 2.5 * (1.0 - table["r_c"])))
        measured["f_c"] = comp["peak_stress"]
        runs += 1
    return {
        "material": mat.name,
        "table": table,
        "targets": targets,
        "measured": measured,
        "residual": {k: measured[k] / v - 1.0 for k, v in targets.items()},
        "f_c_ceiling": ceiling,
        "lab_runs": runs,
        "nu": final["nu"],
        "axis": final["axis"],
        "lattice": final["lattice"],
    }


def _ft(targets: dict, first: dict, scale: float) -> float:
    """The tensile strength the ``f_c`` ratio is taken against [Pa]."""
    return targets.get("f_t", first["peak_stress"] * scale)


def block(res: dict) -> str:
    """The ``[[material]]`` block to paste into a deck, measured values beside targets."""
    t = res["table"]
    lines = ["[[material]]"]
    for k, v in t.items():
        if isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif k in ("r_t", "r_c"):
            lines.append(f"{k} = {v:.10g}")
        else:
            lines.append(f"{k} = {v:.8g}")
    lines.append(f"# pmpar lab --fit on the {res['lattice']} lattice along {res['axis']}, "
                 f"{res['lab_runs']} lab runs:")  # fmt: skip
    for k, v in res["targets"].items():
        m = res["measured"][k]
        lines.append(
            f"#   {k:<4} target {v:.5g} Pa, measured {m:.5g} Pa, residual "
            f"{100 * res['residual'][k]:+.2f} %"
        )
    return "\n".join(lines)
