"""The package's import graph: no cycle between the faces, communication below the loop."""

from __future__ import annotations

import ast

from conftest import ROOT

PKG = ROOT / "pmpar"


def _imports(path) -> set[str]:
    """Modules of ``pmpar`` that a file imports (at any depth: inside functions too)."""
    mod = ".".join(path.relative_to(ROOT).with_suffix("").parts)
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("pmpar")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.startswith("pmpar"):
                out.add(name)
                out |= {f"{name}.{a.name}" for a in node.names}
    return out


def test_cli_and_sweep_do_not_import_each_other():
    """The command line dispatches to the sweep; the sweep takes its run from the runner."""
    for path in PKG.rglob("*.py"):
        if path.name != "cli.py" and path.name != "__main__.py":
            assert not any(m.startswith("pmpar.cli") for m in _imports(path)), path
    assert "pmpar.runner.run_deck" in _imports(PKG / "cli.py")
    assert "pmpar.runner.run_deck" in _imports(PKG / "sweep.py")


def test_comm_does_not_import_the_step_loop():
    for path in sorted((PKG / "comm").glob("*.py")):
        bad = {m for m in _imports(path) if m.startswith(("pmpar.sim", "pmpar.runner"))}
        assert not bad, f"{path.name} imports {sorted(bad)}"


def test_warm_up_runs_on_one_rank():
    from mpi4py import MPI

    from pmpar.runner import warm_kernels

    warm_kernels(MPI.COMM_SELF)  # compiles or loads every kernel; must not raise
