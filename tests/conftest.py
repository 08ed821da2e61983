import atexit
import os
import shutil
import tempfile

# Keep tests deterministic and light on the 2-core CI machine.
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

# One persistent compilation cache for the test session: made by the pytest
# process that starts first (the xdist controller), inherited by the workers,
# the notebooks' kernels and the CLI subprocesses, and removed at its exit.
# A program compiled again (after a module's clear_caches, in another
# worker, a subprocess or a notebook) is read back instead of compiled.
# Every program is written, the small ones too (an eager op's program is
# compiled again after each module's clear_caches: read back, it costs
# milliseconds instead of ~50 ms; measured 7 % off three test files run
# together). JAX writes an
# entry in place, without a lock; an entry read while it is being written
# (or left partial by a killed process) fails to load, and JAX then warns
# and compiles. A cache the user set (JAX_COMPILATION_CACHE_DIR) is used as is.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="jaxvs-test-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ.update(JAX_COMPILATION_CACHE_DIR=_cache, JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")


# XLA's legacy CPU fusion emitters for the test session: the same HLO
# programs compiled 25-45 % faster (measured on the closed loop: forward
# 17.5-19.8 s -> 9.5-11.5 s, its float64 gradient 43 -> 33 s, 2 loaded
# cores), and the suite is compile-bound. They round differently in the last
# bits (tests compare against references and invariants with tolerances
# derived from the arithmetic, and programs they compare bit for bit run
# under the same flags); README's numbers come from XLA's defaults, which
# jaxvs itself never changes. The flag is probed once in a subprocess (an
# XLA that no longer knows it aborts on an unknown flag) and inherited by
# the workers, kernels and CLI subprocesses. JAXVS_TEST_XLA_DEFAULTS=1 keeps
# XLA's defaults: CI runs the tests marked ``reference`` again that way
# (.ci/run), so that the numerical references hold for the code users run.
_LEGACY_EMITTERS = "--xla_cpu_use_fusion_emitters=false"
# And LLVM's backend at optimization level 0 for the session: the same
# programs compile in about half the time (the 8-run closed loop of 2 s:
# 9.4 -> 4.3 s of compile, 2 cores) and run about 2x slower (0.06 -> 0.13 s),
# which the suite's small runs do not feel; results round differently in
# the last bits (2e-6 relative on that run's summed errors), as with the
# emitters. Probed and inherited the same way; JAXVS_TEST_XLA_DEFAULTS=1
# keeps XLA's defaults for both.
_FAST_COMPILE = "--xla_backend_optimization_level=0"


def _probe_xla_flag(flag):
    import subprocess
    import sys

    env = dict(os.environ, XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} {flag}".strip(), JAX_PLATFORMS="cpu")
    code = "import jax, jax.numpy as jnp; jax.jit(lambda x: x + 1)(jnp.ones(2)).block_until_ready()"
    try:
        return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, timeout=120).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


if os.environ.get("JAXVS_TEST_XLA_DEFAULTS") != "1" and "JAXVS_TEST_XLA_PROBED" not in os.environ:
    os.environ["JAXVS_TEST_XLA_PROBED"] = "1"  # the xdist workers inherit the result
    for _flag in (_LEGACY_EMITTERS, _FAST_COMPILE):
        if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", "") and _probe_xla_flag(_flag):
            os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_flag}".strip()

import hypothesis  # noqa: E402  (after the environment above, which the workers inherit)
import pytest  # noqa: E402


hypothesis.settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
hypothesis.settings.load_profile("ci")


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop every compiled program after each test module. A full session
    compiles the closed loop a few hundred times; kept alive (jit caches of
    module-level functions hold them), the XLA process aborted in its ~170th
    test, twice, in compile or cache-write (jaxlib 0.10.2, 2 cores, 24 GiB;
    the per-process memory-map limit is 65,530): tests share compiles within
    a module, hardly across modules."""
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


# Heavy files first. pytest-xdist (--dist loadfile) hands whole files to
# the workers; by default it orders them by their number of tests, which
# left the long notebook and tuning files to start late on one worker while
# the other idled. With --no-loadscope-reorder (pyproject.toml) it keeps the
# collection order, and this hook puts first the files with a test marked
# ``jobs`` (its work runs in other processes: the notebooks' kernels, the
# 2-process job, whose CPU time is several times their one test's count),
# then the files with the most tests marked ``slow`` (the marks are the one
# record of what is heavy: no timing table to keep).
def pytest_collection_modifyitems(session, config, items):
    slow, jobs = {}, set()
    for item in items:
        slow[item.path] = slow.get(item.path, 0) + (item.get_closest_marker("slow") is not None)
        if item.get_closest_marker("jobs") is not None:
            jobs.add(item.path)
    items.sort(key=lambda item: (item.path not in jobs, -slow[item.path]))  # stable: a file's own order is kept


# Where the suite's time goes (opt in: JAXVS_COMPILE_LOG=DIR): every XLA
# compile or persistent-cache read (JAX's backend_compile_duration event:
# its function name and seconds) and every trace to a jaxpr, per test, one
# JSON line each in DIR/<worker>.jsonl. The suite is compile-bound; this is
# what tells a test that compiles its own program from one that could share
# another's. Summarize with `python tests/compile_log.py DIR`.
_COMPILE_LOG = os.environ.get("JAXVS_COMPILE_LOG")
_current_test = {"id": "(collection)"}

if _COMPILE_LOG:
    import json

    from jax import monitoring

    _log_file = os.path.join(_COMPILE_LOG, f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.jsonl")
    os.makedirs(_COMPILE_LOG, exist_ok=True)

    def _on_duration(event, duration, **kwargs):
        if event in ("/jax/core/compile/backend_compile_duration", "/jax/core/compile/jaxpr_trace_duration"):
            with open(_log_file, "a") as f:
                f.write(json.dumps({"test": _current_test["id"], "event": event.rsplit("/", 1)[-1],
                                    "fun": kwargs.get("fun_name"), "s": round(duration, 4)}) + "\n")

    monitoring.register_event_duration_secs_listener(_on_duration)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    _current_test["id"] = item.nodeid  # before the test's fixtures (a module fixture's compiles count to its first test)


@pytest.fixture
def v1_gains(tmp_path):
    """A function writing a copy of a jaxvs 0.1 (schema 1) gains file from
    tests/golden/files into tmp_path, optionally changed by ``mutate(data)``:
    the files 0.1 wrote, which keep loading."""
    import json
    from pathlib import Path

    def make(name: str = "gains_v1_smc", mutate=None, to: str = "v1.json"):
        data = json.loads((Path(__file__).parent / "golden" / "files" / f"{name}.json").read_text())
        if mutate is not None:
            mutate(data)
        path = tmp_path / to
        path.write_text(json.dumps(data, allow_nan=True))
        return path

    return make
