"""mkdocs hook: the project's notebooks as the site's ``notebooks/`` pages.

The notebooks live in ``notebooks/`` at the repository root (where users
open them and the suite runs them), not under ``docs/``. This hook adds them
to the site's files before mkdocs-jupyter renders them, so a plain
``mkdocs build --strict`` works from a clone. ``JAXVS_DOCS_NOTEBOOKS=DIR``
takes them from ``DIR`` instead, a folder called ``notebooks`` (executed
copies with their outputs: ``python docs/build.py`` and ``tests/test_docs.py``
set it).
"""

from __future__ import annotations

import os
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[1]
#: The environment variable naming a folder of (executed) notebooks to render instead.
NOTEBOOKS_ENV = "JAXVS_DOCS_NOTEBOOKS"


def notebook_folder() -> Path:
    """Where the site's notebooks come from: ``$JAXVS_DOCS_NOTEBOOKS`` or ``notebooks/``."""
    folder = Path(os.environ.get(NOTEBOOKS_ENV) or ROOT / "notebooks").resolve()
    if not folder.is_dir():
        raise FileNotFoundError(f"{NOTEBOOKS_ENV}: no folder {folder}")
    if folder.name != "notebooks":  # the pages are notebooks/NAME.ipynb below the folder's parent
        raise ValueError(f"{NOTEBOOKS_ENV} must name a folder called 'notebooks', got {folder}")
    return folder


@event_priority(100)  # before mkdocs-jupyter (priority 0) turns the .ipynb files into pages
def on_files(files, config):
    folder = notebook_folder()
    for nb in sorted(folder.glob("*.ipynb")):
        uri = f"notebooks/{nb.name}"
        existing = files.get_file_from_path(uri)
        if existing is not None:
            files.remove(existing)
        # A file of the folder's parent (not File.generated: mkdocs-jupyter
        # reads the notebook through the file's src_dir).
        files.append(File(uri, str(folder.parent), config["site_dir"], config["use_directory_urls"]))
    return files
