"""Shared helpers: machine info, timing, atomic JSON output."""

from __future__ import annotations

import time
from pathlib import Path

import jax

from jaxvs.files import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"


def machine_info() -> dict:
    """jaxvs.bench's machine info for the default device, plus every device JAX sees."""
    from jaxvs.bench import machine_info as _info

    return {**_info(jax.devices()[0]), "devices": [str(d) for d in jax.devices()], "backend": jax.default_backend()}


def best_of(fn, repeats: int = 3) -> float:
    """Smallest wall time of ``fn()`` over ``repeats`` runs [s] (fn must block)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def write_json(path: Path, payload: dict) -> Path:
    """Atomic JSON write (temp file + rename); NaN as null, +-inf as "inf" / "-inf" (strict JSON)."""
    from jaxvs.files import jsonable

    return atomic_write_json(path, jsonable(payload))
