"""The package's shape: no module reaches into another's private names, each
name has one import path, and no import cycles."""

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


def _defined_names(path: Path) -> set:
    """Names a module defines at its top level (functions, classes, assignments)."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
    return names


def _reexport_imports(sources: dict, modules: dict) -> list:
    """Names taken from a module (not a package) of ``modules`` ({dotted
    name: path}) that it does not define, in ``sources`` ({path: text}):
    ``from M import name`` and ``alias.name`` on an imported ``M``. Each is
    a second import path for a name another module owns."""
    defined = {m: _defined_names(p) for m, p in modules.items()}

    def foreign(module, name):
        return (module in modules and modules[module].name != "__init__.py" and name not in defined[module]
                and f"{module}.{name}" not in modules and not name.startswith("__"))

    found = []
    for f, text in sources.items():
        parts = list(f.relative_to(ROOT).with_suffix("").parts)
        package = parts[:-1]
        tree = ast.parse(text)
        aliases = {}  # local name -> module
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                aliases.update({a.asname: a.name for a in node.names if a.asname})
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    module = ".".join(package[:len(package) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    module = node.module
                for a in node.names:
                    if f"{module}.{a.name}" in modules:
                        aliases[a.asname or a.name] = f"{module}.{a.name}"
                    elif foreign(module, a.name):
                        found.append(f"{f.relative_to(ROOT)}:{node.lineno}: from {module} import {a.name}")
        rebound = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Store)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and node.value.id not in rebound):
                if foreign(aliases[node.value.id], node.attr):
                    found.append(f"{f.relative_to(ROOT)}:{node.lineno}: {aliases[node.value.id]}.{node.attr}")
    return sorted(set(found))


def test_each_name_is_imported_from_the_module_that_defines_it():
    """One import path per name: a module is imported from where it is
    defined, or from its package (whose ``__init__`` re-exports the public
    names); no module re-exports another module's names."""
    modules = {}
    for d in ("jaxvs", "tuning"):
        for p in (ROOT / d).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    sources = {p: p.read_text() for d in ("jaxvs", "tuning", "benchmarks", "tests") for p in sorted((ROOT / d).rglob("*.py"))}
    found = _reexport_imports(sources, modules)
    assert found == [], "\n".join(found)
    # The check sees a second path when there is one (a module checked as if it were in jaxvs/sim; nothing is written).
    probe = {ROOT / "jaxvs" / "sim" / "_probe.py": "from .closed_loop import SimConfig\nfrom .config import SimConfig\n"}
    assert _reexport_imports(probe, modules) == ["jaxvs/sim/_probe.py:1: from jaxvs.sim.closed_loop import SimConfig"]


def test_names_kept_for_old_import_paths_are_gone():
    """Before 1.0 a rename leaves no alias behind (CHANGELOG says where each went)."""
    import importlib

    import pytest

    import tuning
    from jaxvs import cli
    from jaxvs.sim import closed_loop

    assert not {"SimConfig", "SimState", "Trace", "default_sim_config", "Faults", "SENSING", "CONTROLLERS"} & set(closed_loop.__all__)
    for name in ("PAPER_TABLE2", "PAPER_TABLE3", "PAPER_FRAME_RATE", "MAX_RUNS", "_sim_config", "_SENSING_CHOICES"):
        assert not hasattr(cli, name), f"jaxvs.cli.{name}"
    for name in ("run_tune", "check_out", "TRAIN_MISMATCH", "NO_MISMATCH"):
        assert not hasattr(tuning, name), f"tuning.{name}"
    for gone in ("jaxvs._lazy", "jaxvs._io_util", "jaxvs._progress", "jaxvs.reports", "jaxvs.sim.record", "jaxvs.sim.limits",
                 "jaxvs.control.limits", "jaxvs.vision.calibrate", "jaxvs.vision.calibration", "tuning._cli"):
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module(gone)
    # Behaviour kept for old calls is gone too: a frame's record reads as attributes only (not as the dict
    # step once returned), TuneConfig has no second name for its gradient, compare no unused column list.
    from jaxvs.sim import compare
    from jaxvs.sim.records import StepRecord

    assert not any(hasattr(StepRecord, m) for m in ("keys", "__getitem__", "__iter__"))
    assert not hasattr(tuning.TuneConfig(), "estimator_gradient") and not hasattr(compare, "COMPARISON_COLUMNS")


def test_tuning_uses_only_public_jaxvs_names():
    """tuning builds on jaxvs as a user would: no ``jaxvs._*`` module and no private name."""
    found = []
    for p in sorted((ROOT / "tuning").rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            found += [f"{p.relative_to(ROOT)}:{node.lineno}: {n}" for n in names
                      if n.split(".")[0] == "jaxvs" and any(part.startswith("_") for part in n.split("."))]
    assert found == [], "\n".join(found)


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
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib' or m in ('jaxvs.tables', 'jaxvs.plots')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert out.strip() == "[]", out
    # The formatting and plotting live in jaxvs.tables and jaxvs.plots only (no names kept where they were).
    from jaxvs.sim import compare, robustness

    for module, name in ((compare, "format_comparison"), (compare, "plot_comparison"), (robustness, "format_robustness"),
                         (robustness, "plot_robustness")):
        assert not hasattr(module, name), f"{module.__name__}.{name}"


def test_nothing_outside_tuning_imports_its_private_modules():
    found = []
    for d in ("jaxvs", "benchmarks", "notebooks", "tests", "docs"):
        for p in sorted((ROOT / d).rglob("*.py")) + sorted((ROOT / d).rglob("*.ipynb")) + sorted((ROOT / d).rglob("*.md")):
            if p == Path(__file__).resolve():
                continue  # this file names them to check they are gone
            for i, line in enumerate(p.read_text().splitlines(), 1):
                if "tuning._" in line and ("import" in line or "tuning._" in line.split("#")[0]):
                    found.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert found == [], "\n".join(found)


def _marked(node, name: str) -> bool:
    return any(isinstance(d, (ast.Attribute, ast.Call)) and name in ast.unparse(d) for d in node.decorator_list)


def test_every_test_file_has_a_test_that_is_not_slow():
    """`pytest -m "not slow"` (the inner loop) runs something of every file."""
    files = sorted((ROOT / "tests").glob("test_*.py"))
    assert len(files) > 20
    only_slow = []
    for p in files:
        tree = ast.parse(p.read_text())
        module_slow = any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in n.targets)
                          and "slow" in ast.unparse(n.value) for n in tree.body)
        tests = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")]
        if module_slow or not tests or all(_marked(t, "mark.slow") for t in tests):
            only_slow.append(p.name)
        # A test marked jobs (scheduled first: its work runs in other processes) is slow too, so that the
        # inner loop leaves it out.
        jobs_not_slow = [t.name for t in tests if _marked(t, "mark.jobs") and not _marked(t, "mark.slow")]
        assert jobs_not_slow == [], (p.name, jobs_not_slow)
    assert only_slow == [], only_slow


def test_every_pytree_class_of_jaxvs_has_a_structure_of_its_own():
    """jaxlib 0.10's ``register_dataclass`` treedefs compare equal across
    classes with as many fields (their hashes differ): a JAX cache that finds
    an entry by equality then handed a PBVS tuning step the gradient
    structure of an SMC one (RawGains for RawPBVSGains), depending on which
    programs ran before. Every jaxvs pytree is registered through
    ``jaxvs._pytree.pytree_dataclass``, whose treedefs carry their class."""
    import dataclasses
    import importlib
    import pkgutil

    import jax

    import jaxvs

    classes = {}
    for info in pkgutil.walk_packages(jaxvs.__path__, "jaxvs."):
        if info.name.startswith(("jaxvs.cli", "jaxvs.bench", "jaxvs.__main__", "jaxvs.launch")):
            continue
        module = importlib.import_module(info.name)
        for obj in vars(module).values():
            if isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == info.name:
                inst = object.__new__(obj)
                for f in dataclasses.fields(obj):
                    object.__setattr__(inst, f.name, 0.0)
                tree = jax.tree_util.tree_structure(inst)
                if not jax.tree_util.treedef_is_leaf(tree):
                    classes[obj] = tree
    assert len(classes) >= 20, sorted(c.__name__ for c in classes)
    equal = [(a.__name__, b.__name__) for a, ta in classes.items() for b, tb in classes.items() if a is not b and ta == tb]
    assert not equal, equal


#: docs/architecture.md's layers, top (imported by all) to bottom: a module imports only from its own layer or
#: the ones above it; the units of MODELS and of APPLICATIONS do not import one another.
LAYERS = (
    ("foundation", ("jaxvs", "jaxvs.names", "jaxvs.files", "jaxvs._validate", "jaxvs._pytree", "jaxvs._precision",
                    "jaxvs._linalg", "jaxvs._random", "jaxvs._carry", "jaxvs.geometry", "jaxvs.camera", "jaxvs.stats", "jaxvs.progress",
                    "jaxvs.compilation", "jaxvs.distributed", "jaxvs.launch", "jaxvs.tables")),
    ("models", ("jaxvs.robot", "jaxvs.control", "jaxvs.estimation")),
    ("files", ("jaxvs.io", "jaxvs.camera_file", "jaxvs._gains_v1", "jaxvs.servo_log", "jaxvs.mount_file", "jaxvs.video_sidecar",
               "jaxvs.camera_formats")),
    ("loop", ("jaxvs.sim",)),
    ("uses of the loop", ("jaxvs.servo_checks", "jaxvs.identify", "jaxvs.vision", "jaxvs.plots", "jaxvs.paper")),
    ("applications", ("jaxvs.runtime", "tuning")),
    ("commands", ("jaxvs.cli", "jaxvs.bench", "jaxvs.__main__", "jaxvs._cli_checks")),
)


def _layer_of(module: str):
    """(layer index, unit) of a package module: the longest unit of LAYERS it is or lies in."""
    found = [(i, unit) for i, (_, units) in enumerate(LAYERS) for unit in units
             if module == unit or module.startswith(unit + ".")]
    return max(found, key=lambda f: len(f[1])) if found else None


def _layer_violations(graph: dict) -> list:
    wrong = []
    for module, deps in sorted(graph.items()):
        (layer, unit) = _layer_of(module)
        for dep in sorted(deps):
            (dep_layer, dep_unit) = _layer_of(dep)
            below = dep_layer > layer
            sideways = dep_layer == layer and dep_unit != unit and LAYERS[layer][0] in ("models", "applications")
            if below or sideways:
                wrong.append(f"{module} ({LAYERS[layer][0]}) imports {dep} ({LAYERS[dep_layer][0]})")
    return wrong


def test_each_layer_imports_only_its_own_and_the_layers_above():
    graph = _import_graph(_package_sources())
    unmapped = sorted(m for m in graph if _layer_of(m) is None)
    assert not unmapped, f"modules docs/architecture.md places nowhere: {unmapped}"
    assert _layer_violations(graph) == []
    # The check finds a model importing the loop, one model importing another and the tuner importing the runtime.
    probe = {**graph, "jaxvs.control.smc": graph["jaxvs.control.smc"] | {"jaxvs.sim.closed_loop", "jaxvs.robot.kinematics"},
             "tuning._tune": graph["tuning._tune"] | {"jaxvs.runtime"}}
    assert _layer_violations(probe) == ["jaxvs.control.smc (models) imports jaxvs.robot.kinematics (models)",
                                        "jaxvs.control.smc (models) imports jaxvs.sim.closed_loop (loop)",
                                        "tuning._tune (applications) imports jaxvs.runtime (applications)"]
