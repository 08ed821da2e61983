"""The package's shape: no module reaches into another's private names, and
names moved between modules keep working at their old import paths."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _private_imports(path: Path, source: str | None = None) -> list[str]:
    """``from X import _name`` where ``_name`` is not a private module, and
    ``module._name`` attribute reads on an imported module (``source``: the
    text of a module at ``path`` that need not exist)."""
    tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
    imported_modules = set()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported_modules.update((a.asname or a.name).split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = path.parent
            for _ in range(max(node.level - 1, 0)):
                base = base.parent
            if node.level:
                where = base.joinpath(*node.module.split(".")) if node.module else base
            else:
                where = ROOT.joinpath(*node.module.split(".")) if node.module else None
            for a in node.names:
                if not a.name.startswith("_") or a.name.startswith("__"):
                    if a.asname:
                        imported_modules.add(a.asname)
                    else:
                        imported_modules.add(a.name)
                    continue
                is_module = where is not None and ((where / f"{a.name}.py").exists() or (where / a.name).is_dir())
                if not is_module:
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}: from {'.' * node.level}{node.module or ''} import {a.name}")
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                and isinstance(node.value, ast.Name) and node.value.id in imported_modules):
            found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {node.value.id}.{node.attr}")
    return found


def test_no_module_imports_another_modules_private_names():
    files = [p for d in ("jaxvs", "tuning", "benchmarks") for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 40
    found = [hit for f in files for hit in _private_imports(f)]
    assert found == [], "\n".join(found)
    # The check sees a private import when there is one (a module checked as if it were in jaxvs/sim; nothing is written).
    probe = ROOT / "jaxvs" / "sim" / "_probe_private_import.py"
    assert len(_private_imports(probe, "from .closed_loop import _observe\nfrom . import closed_loop as cl\nx = cl._kinematics\n")) == 2
    assert _private_imports(probe, "from .. import _pytree\nfrom .closed_loop import rollout\n") == []


def test_moved_names_keep_their_old_import_paths():
    from jaxvs import sim
    from jaxvs.sim import closed_loop, sensor

    assert closed_loop.Faults is sensor.Faults is sim.Faults
    from jaxvs.sim import config, records

    # The loop's settings and records moved out of closed_loop, which re-exports them.
    assert closed_loop.SimConfig is config.SimConfig is sim.SimConfig
    assert closed_loop.default_sim_config is config.default_sim_config and closed_loop.SENSING is config.SENSING
    assert closed_loop.Trace is records.Trace and closed_loop.StepRecord is records.StepRecord
    from jaxvs.control import smc
    from jaxvs._validate import per_axis

    assert smc.AXES == ("x", "y", "z", "A", "B") and per_axis("beta", 0.5).shape == (5,)
    from jaxvs import camera, cli

    assert cli.PAPER_FRAME_RATE == camera.PAPER_FRAME_RATE and sim.default_sim_config().dt == 1.0 / camera.PAPER_FRAME_RATE


def _import_graph(sources: dict) -> dict:
    """module -> the package modules it imports, anywhere in its text (a
    function's deferred import included), from {module name: (path, source)}."""
    graph = {}
    for name, (path, text) in sources.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        edges = set()
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ImportFrom):
                parts = package.split(".")
                base = (".".join(parts[:len(parts) - (node.level - 1)] + ([node.module] if node.module else []))
                        if node.level else node.module)
                for a in node.names:
                    edges.add(f"{base}.{a.name}" if f"{base}.{a.name}" in sources else base)
            elif isinstance(node, ast.Import):
                edges.update(a.name for a in node.names)
        graph[name] = {e for e in edges if e in sources and e != name}
    return graph


def _cycles(graph: dict) -> list:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, found, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def _package_sources() -> dict:
    out = {}
    for d in ("jaxvs", "tuning"):
        for p in sorted((ROOT / d).rglob("*.py")):
            name = ".".join(p.relative_to(ROOT).with_suffix("").parts)
            out[name[: -len(".__init__")] if name.endswith(".__init__") else name] = (p, p.read_text())
    return out


def test_the_package_has_no_import_cycles():
    sources = _package_sources()
    assert len(sources) > 60
    assert _cycles(_import_graph(sources)) == []
    # The check finds a cycle through a deferred import.
    probe = {**sources, "jaxvs.sim.scenarios": (sources["jaxvs.sim.scenarios"][0],
                                                sources["jaxvs.sim.scenarios"][1] + "\ndef f():\n    from .closed_loop import rollout\n")}
    assert any("jaxvs.sim.scenarios" in c for c in _cycles(_import_graph(probe)))


def test_importing_jaxvs_sim_loads_no_plotting():
    import subprocess
    import sys

    code = ("import sys, jaxvs.sim, jaxvs.sim.compare, jaxvs.sim.robustness; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib' or m in ('jaxvs.reports', 'jaxvs.plots')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert out.strip() == "[]", out
    # The report functions moved to jaxvs.reports stay importable from their old modules.
    from jaxvs import reports
    from jaxvs.sim import compare, robustness

    assert compare.format_comparison is reports.format_comparison and robustness.plot_robustness is reports.plot_robustness
    with __import__("pytest").raises(AttributeError):
        compare.no_such_name


def test_nothing_outside_tuning_imports_its_private_modules():
    found = []
    for d in ("jaxvs", "benchmarks", "notebooks"):
        for p in sorted((ROOT / d).rglob("*.py")) + sorted((ROOT / d).rglob("*.ipynb")):
            for i, line in enumerate(p.read_text().splitlines(), 1):
                if "tuning._" in line and ("import" in line or "tuning._" in line.split("#")[0]):
                    found.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert found == [], "\n".join(found)
