"""Progress bars for long work (the tuner, large evaluations, rendered runs):
tqdm's notebook widget where it can draw, else the text bar.

``tqdm.auto`` picks the widget inside Jupyter even when ipywidgets is not
installed, and then warns "IProgress not found" and shows no bar; here the
widget is used only when ipywidgets imports."""

from __future__ import annotations

__all__ = ["progress_bar"]


def progress_bar(*args, **kwargs):
    """A ``tqdm`` bar (same arguments)."""
    try:
        import ipywidgets  # noqa: F401

        from tqdm.auto import tqdm
    except ImportError:
        from tqdm.std import tqdm
    return tqdm(*args, **kwargs)
