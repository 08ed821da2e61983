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
