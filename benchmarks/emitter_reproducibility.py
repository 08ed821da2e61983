"""The same `jaxvs tune` under two XLA CPU code generators: do the gains agree?

A stand-in for "another machine gives the same gains": `jaxvs tune` on its
defaults (float32) once with XLA's default CPU emitters and once with the
legacy ones (``XLA_FLAGS=--xla_cpu_use_fusion_emitters=false``), which
round differently in the last bits. Reported: both gain sets, the largest
relative difference of any gain (lambda, beta0, eps) and each run's wall
time. Writes ``benchmarks/results/emitter_reproducibility.json``.

    python -m benchmarks.emitter_reproducibility [--config FILE]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxvs.io import load_gains

from ._common import RESULTS, machine_info, write_json

LEGACY = "--xla_cpu_use_fusion_emitters=false"


def tune(flags: str, out: Path, config: str | None) -> tuple[dict, float]:
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "jaxvs", "--no-compile-cache", "tune", "--quiet", "--out", str(out)]
    if config:
        cmd += ["--config", config]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    gains = load_gains(out / "tuned_gains.json").as_dict()  # eps in the law's surface units, as the API gives it
    return gains, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="a TuneConfig JSON file (default: the built-in config)")
    ap.add_argument("--out", default=str(RESULTS / "emitter_reproducibility.json"))
    args = ap.parse_args(argv)
    base = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if f != LEGACY)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, flags in (("default", base), ("legacy", f"{base} {LEGACY}".strip())):
            gains, seconds = tune(flags, Path(tmp) / name, args.config)
            runs[name] = {"xla_flags": flags, "gains": gains, "seconds": seconds}
    rel = {k: float(np.max(np.abs(np.subtract(runs["default"]["gains"][k], runs["legacy"]["gains"][k]))
                           / np.maximum(np.abs(runs["default"]["gains"][k]), 1e-12)))
           for k in ("lambda_", "beta0", "eps")}
    out = {"machine": machine_info(), "runs": runs, "max_relative_difference": rel, "worst": max(rel.values())}
    write_json(args.out, out)
    for name, r in runs.items():
        print(f"{name:8s} ({r['seconds']:.0f} s): " + " | ".join(f"{k} " + " ".join(f"{v:.4g}" for v in r["gains"][k])
                                                            for k in ("lambda_", "beta0", "eps")))
    print("largest relative difference: " + ", ".join(f"{k} {v:.2%}" for k, v in rel.items()) + f" -> {args.out}")


if __name__ == "__main__":
    main()
