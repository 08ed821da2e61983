"""Shared helpers: machine info, timing, atomic JSON output."""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from jaxvs._io_util import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"


def machine_info() -> dict:
    import importlib.metadata as md

    def v(name):
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return None

    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "jaxlib": v("jaxlib"),
        "numpy": np.__version__,
        "filterpy": v("filterpy"),
        "devices": [str(d) for d in jax.devices()],
        "backend": jax.default_backend(),
    }


def best_of(fn, repeats: int = 3) -> float:
    """Smallest wall time of ``fn()`` over ``repeats`` runs [s] (fn must block)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def write_json(path: Path, payload: dict) -> Path:
    """Atomic JSON write (temp file + rename)."""
    return atomic_write_json(path, payload)
