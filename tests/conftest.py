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
# bits (tests compare against references and invariants with tolerances, and
# programs they compare bit for bit run under the same flags); README's
# numbers come from XLA's defaults, which jaxvs itself never changes. The
# flag is probed once in a subprocess (an XLA that no longer knows it aborts
# on an unknown flag) and inherited by the workers, kernels and CLI
# subprocesses. JAXVS_TEST_XLA_DEFAULTS=1 keeps XLA's defaults.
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

import hypothesis
import pytest


def _legacy_emitters_on() -> bool:
    return _LEGACY_EMITTERS in os.environ.get("XLA_FLAGS", "").split()


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    """A test marked ``both_emitters`` checks a property that must not depend
    on how XLA's CPU code rounds: besides running here, it runs in a pytest
    subprocess with the other emitters (XLA's defaults under the session's
    legacy emitters, and the legacy ones under XLA's defaults; the other
    run compiles at XLA's default optimization level)."""
    if pyfuncitem.get_closest_marker("both_emitters") is None or os.environ.get("JAXVS_TEST_OTHER_EMITTERS") == "1":
        return None
    import subprocess
    import sys

    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if f not in (_LEGACY_EMITTERS, _FAST_COMPILE)]
    if not _legacy_emitters_on():
        if not _probe_xla_flag(_LEGACY_EMITTERS):
            return None  # an XLA without the legacy emitters: there is only one
        flags.append(_LEGACY_EMITTERS)
    env = dict(os.environ, XLA_FLAGS=" ".join(flags), JAXVS_TEST_XLA_DEFAULTS="1", JAXVS_TEST_OTHER_EMITTERS="1")
    env.pop("PYTEST_XDIST_WORKER", None)
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "0", pyfuncitem.nodeid],
                         cwd=str(pyfuncitem.config.rootpath), env=env, capture_output=True, text=True)
    if run.returncode != 0:
        pytest.fail(f"{pyfuncitem.nodeid} with XLA_FLAGS={env['XLA_FLAGS']!r}:\n{run.stdout[-6000:]}\n{run.stderr[-2000:]}",
                    pytrace=False)
    return None  # and the test runs here too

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


# Heaviest test files first. pytest-xdist (--dist loadfile) hands whole files
# to the workers; by default it orders them by their number of tests, which
# left the 6-minute notebooks and tuning files to start late on one worker
# while the other one idled. With --no-loadscope-reorder (pyproject.toml)
# it keeps the collection order, and this hook makes it longest first. Seconds of test time per file on the 2-core machine (pytest
# --durations=0, with the legacy emitters); a file not listed goes after these, in its usual order.
_FILE_SECONDS = {
    "test_tuning.py": 560, "test_closed_loop.py": 450, "test_reliability.py": 270, "test_docs.py": 296,
    "test_sharding.py": 131, "test_cascade.py": 85, "test_estimation.py": 55, "test_controllers.py": 86, "test_paper_law.py": 80,
    "test_vision.py": 78, "test_real_camera.py": 73, "test_pytrees.py": 67, "test_robots.py": 61, "test_safe_stop.py": 60,
    "test_cli.py": 60, "test_identify.py": 60, "test_limits.py": 57, "test_numerics.py": 51, "test_joint_margins.py": 41,
    "test_gate.py": 37, "test_input_checks.py": 36,
}


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: -_FILE_SECONDS.get(item.path.name, 0))  # stable: a file's own order is kept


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
