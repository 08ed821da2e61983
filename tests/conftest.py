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

import hypothesis
import pytest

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
# --durations=0); a file not listed goes after these, in its usual order.
_FILE_SECONDS = {
    "test_closed_loop.py": 404, "test_tuning.py": 351, "test_docs.py": 337, "test_reliability.py": 189,
    "test_sharding.py": 148, "test_cli.py": 138, "test_pytrees.py": 135, "test_controllers.py": 128,
    "test_robots.py": 127, "test_estimation.py": 123, "test_vision.py": 112, "test_safe_stop.py": 79,
    "test_real_camera.py": 77, "test_limits.py": 61,
}


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: -_FILE_SECONDS.get(item.path.name, 0))  # stable: a file's own order is kept
