import os

# Keep tests deterministic and light on the 2-core CI machine.
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import hypothesis
import pytest

hypothesis.settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
hypothesis.settings.load_profile("ci")


@pytest.fixture
def jax_cache_env(tmp_path):
    """The environment for test subprocesses that run the same program: a
    persistent compilation cache of their own (a fresh folder), so only the
    first of them compiles. (The pytest process itself does not use one: in
    a long session a cache write segfaulted once in jaxlib 0.10.2.)"""
    return dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jax_cache"),
                JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")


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
