"""The docs: the notebooks run and every plotting cell shows its figure, the
getting-started page's examples and the docstring examples run, and the
site (API reference, pages, executed notebooks) builds with mkdocs --strict."""

import doctest
import importlib
import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def _build_module():
    spec = importlib.util.spec_from_file_location("jaxvs_docs_build", ROOT / "docs" / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """The four notebooks, executed once (in parallel kernels) for both the image count and the site."""
    return _build_module().execute_notebooks(ROOT / "notebooks", tmp_path_factory.mktemp("executed") / "notebooks")


_PLOTTING = re.compile(r"\bplt\.|\bImage\(|\.plot\(|\bplots\.plot_")


@pytest.mark.slow
@pytest.mark.jobs
def test_every_plotting_cell_of_every_notebook_shows_an_image(executed):
    import nbformat

    assert [p.name for p in executed] == ["01_reproduce_paper.ipynb", "02_monte_carlo.ipynb", "03_tune_gains.ipynb",
                                          "04_identify_then_tune.ipynb"]
    total = 0
    for path in executed:
        nb = nbformat.read(path, as_version=4)
        for i, cell in enumerate(nb.cells):
            if cell.cell_type != "code" or not _PLOTTING.search(cell.source):
                continue
            images = [o for o in cell.outputs if "image/png" in o.get("data", {})]
            errors = [o for o in cell.outputs if o.get("output_type") == "error"]
            assert not errors and images, f"{path.name} cell {i} shows no figure:\n{cell.source[:300]}"
            total += len(images)
    assert total >= 10  # the four notebooks show 10 figures today


@pytest.mark.slow
def test_getting_started_examples_run(capsys):
    """Every ```python block of docs/getting-started.md, in order, in one namespace."""
    text = (ROOT / "docs" / "getting-started.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 4
    namespace = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"getting-started.md block {i}", "exec"), namespace)  # noqa: S102
    out = capsys.readouterr().out
    assert "(60, 5)" in out
    assert namespace["per_set"].per_run["chattering"].shape == (4, 5) and len(namespace["log"]) == 2


@pytest.mark.slow
def test_readme_python_blocks_run_as_written_in_a_fresh_process(tmp_path):
    """README's ```python blocks, in order, in a new interpreter (nothing
    imported for them). Their runs are getting-started's (the same PD law,
    trajectories, seeds and tune), so the session's compile cache serves
    their programs."""
    import json
    import subprocess
    import sys

    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)
    assert blocks
    check = ("\nimport json as _json, numpy as _np\n"
             "print('README', _json.dumps({'kp': _np.asarray(tuned.gains.kp).tolist(), 'pd': list(_np.shape(pd.per_run['rms_error'])),"
             " 'ur_valid': int(ur.aggregate['n_valid']), 'steps': tuned.steps_run}))\n")
    script = tmp_path / "readme.py"
    script.write_text("\n".join(blocks) + check)
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    got = json.loads(next(line for line in run.stdout.splitlines() if line.startswith("README ")).split(" ", 1)[1])
    kp = np.asarray(got["kp"])
    assert kp.shape == (5,) and np.all(np.isfinite(kp)) and np.all(kp > 0)  # softplus: positive by construction
    assert not np.allclose(kp, 1.5)  # two Adam steps moved the start
    assert got["pd"] == [4, 5] and 0 <= got["ur_valid"] <= 4 and got["steps"] == 2


def test_no_sphinx_roles_in_the_sources():
    """Docstrings cross-reference in mkdocstrings' form ([`name`][path]), which
    the strict build resolves; a Sphinx role (:func:`x`) would show raw."""
    role = re.compile(r":(?:func|class|data|mod|meth|attr|obj|exc):`")
    found = [f"{path.relative_to(ROOT)}:{i}" for folder in ("jaxvs", "tuning") for path in sorted((ROOT / folder).rglob("*.py"))
             for i, line in enumerate(path.read_text().splitlines(), 1) if role.search(line)]
    assert not found, found[:10]


def test_docstring_examples_run():
    """Every jaxvs module with a >>> example runs it (a broken example fails here)."""
    found = 0
    for path in sorted((ROOT / "jaxvs").rglob("*.py")):
        if ">>>" not in path.read_text():
            continue
        name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        result = doctest.testmod(importlib.import_module(name), optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
        assert result.failed == 0, name
        found += result.attempted
    assert found >= 8


@pytest.mark.slow
def test_site_builds_strict_with_api_reference_and_notebooks(executed, tmp_path):
    """The plain ``mkdocs build --strict`` (what a user runs after ``pip
    install -e '.[docs]'``), here on the executed notebooks (docs/hooks.py)."""
    import os
    import subprocess
    import sys

    site = tmp_path / "site"
    env = dict(os.environ, JAXVS_DOCS_NOTEBOOKS=str(executed[0].parent), NO_MKDOCS_2_WARNING="1")
    run = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    api = (site / "api" / "sim" / "index.html").read_text()
    for name in ("jaxvs.sim.closed_loop.rollout", "jaxvs.sim.monte_carlo.evaluate", "jaxvs.sim.metrics.metrics_update"):
        assert f'id="{name}"' in api, name
    assert 'id="jaxvs.control.protocol.Controller"' in (site / "api" / "control" / "index.html").read_text()
    # Google-style sections and resolved cross-references, no raw Sphinx roles.
    assert "Returns:" in api and "Raises:" in api and 'href="#jaxvs.sim.config.SimConfig"' in api
    for page in sorted((site / "api").rglob("index.html")):
        raw = re.findall(r":(?:func|class|data|mod|meth|attr|obj|exc):(?:<code>|`)", page.read_text())
        assert not raw, f"{page.parent.name}: raw roles {raw[:3]}"
    assert 'id="tuning.tune"' in (site / "api" / "tuning" / "index.html").read_text()
    for nb in ("01_reproduce_paper", "02_monte_carlo", "03_tune_gains"):
        page = (site / "notebooks" / nb / "index.html").read_text()
        assert "data:image/png;base64" in page, nb  # the executed figures, embedded
    assert "PDFeedforward" in (site / "getting-started" / "index.html").read_text()
