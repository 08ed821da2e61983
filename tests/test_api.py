"""The package's shape: no module reaches into another's private names, and
names moved between modules keep working at their old import paths."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _private_imports(path: Path) -> list[str]:
    """``from X import _name`` where ``_name`` is not a private module, and
    ``module._name`` attribute reads on an imported module."""
    tree = ast.parse(path.read_text(), filename=str(path))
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
    # The check sees a private import when there is one.
    probe = ROOT / "jaxvs" / "sim" / "_probe_private_import.py"
    try:
        probe.write_text("from .closed_loop import _observe\nfrom . import closed_loop as cl\nx = cl._kinematics\n")
        assert len(_private_imports(probe)) == 2
    finally:
        probe.unlink()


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
