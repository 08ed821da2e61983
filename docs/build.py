"""Build the docs site with the notebooks executed: ``mkdocs build --strict``
on executed copies of ``notebooks/``.

    mkdocs build --strict                       # the plain build: notebooks without outputs
    python docs/build.py --out site            # executed notebooks, API reference, getting started
    python docs/build.py --out site --no-execute

The notebooks are executed into a temporary folder (the outputs never land
in the source tree) and handed to the build through ``docs/hooks.py``'s
``JAXVS_DOCS_NOTEBOOKS``. ``tests/test_docs.py`` runs the same functions and
the plain ``mkdocs build --strict`` (a broken docstring, page or notebook
fails the suite).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import os
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _hooks():
    """docs/hooks.py, the mkdocs hook (loaded by path: docs/ is no package)."""
    spec = importlib.util.spec_from_file_location("jaxvs_docs_hooks", Path(__file__).with_name("hooks.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def execute_notebook(src: Path, dst: Path, timeout: int = 900) -> Path:
    """Run ``src`` top to bottom in a fresh kernel (cwd: its folder) and write it with its outputs to ``dst``."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(src, as_version=4)
    # The kernel Jupyter would start: figures through the inline backend (a
    # shell's MPLBACKEND=Agg, as in CI, would make plt.show() display nothing).
    env = dict(os.environ, MPLBACKEND="module://matplotlib_inline.backend_inline")
    client = NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(src.parent)}})
    client.execute(env=env)
    dst.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, dst)
    return dst


def execute_notebooks(src_dir: Path = ROOT / "notebooks", dst_dir: Path | None = None, *, workers: int = 3) -> list[Path]:
    """Every notebook of ``src_dir`` executed into ``dst_dir`` (in parallel kernels)."""
    dst_dir = Path(dst_dir or tempfile.mkdtemp(prefix="jaxvs-notebooks-"))
    sources = sorted(Path(src_dir).glob("*.ipynb"))
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        return list(pool.map(lambda s: execute_notebook(s, dst_dir / s.name), sources))


def build(out: Path, *, notebooks: list[Path] | None = None, execute: bool = True) -> Path:
    """The site in ``out`` (strict: any warning is an error). ``notebooks``:
    already executed notebooks to use (all in one folder called
    ``notebooks``); else they are executed (or, with ``execute=False``,
    rendered without outputs)."""
    from mkdocs.commands.build import build as mkdocs_build
    from mkdocs.config import load_config

    out = Path(out).resolve()
    with tempfile.TemporaryDirectory(prefix="jaxvs-docs-") as tmp:
        if notebooks is None and execute:
            notebooks = execute_notebooks(dst_dir=Path(tmp) / "notebooks")
        folder = None if notebooks is None else {Path(nb).resolve().parent for nb in notebooks}
        if folder is not None and len(folder) != 1:
            raise ValueError(f"notebooks must lie in one folder, got {sorted(map(str, folder))}")
        env = _hooks().NOTEBOOKS_ENV  # the variable the hook reads
        previous = os.environ.get(env)
        if folder is not None:
            os.environ[env] = str(folder.pop())
        try:
            config = load_config(config_file=str(ROOT / "mkdocs.yml"), site_dir=str(out), strict=True)
            mkdocs_build(config)
        finally:
            if previous is None:
                os.environ.pop(env, None)
            else:
                os.environ[env] = previous
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="site", help="output folder (default site/)")
    parser.add_argument("--no-execute", action="store_true", help="render the notebooks without running them")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")  # mkdocs' warnings (strict: errors)
    print(f"wrote {build(Path(args.out), execute=not args.no_execute)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
