"""Test setup: 8 fake CPU devices (so sharding code runs), rank promotion is an error, and
XLA's CPU backend at optimisation level 0: the tests' shapes are tiny, so compiling dominates
their time, and the level-0 backend compiles about 20% faster (tests/test_indoor_env.py: 64 s
against 51 s on the 2-core AMD EPYC). Fusion and every other HLO pass still run; only the
LLVM code generation is unoptimised. A user's own XLA_FLAGS replace all of it.

Compiled programs go to JAX's persistent compilation cache (a folder per user in the system's
temporary folder; JAX_COMPILATION_CACHE_DIR replaces it), shared by the pytest-xdist workers:
tests that compile the same programs (the tiny indoor pipeline's stages, the renderer) compile
them once. A cached program is the same executable, so no number changes. The cache's key
holds the program, the jax and XLA versions and the flags, so a stale entry is never read."""

import os
import tempfile

os.environ.setdefault(
    "XLA_FLAGS", "--xla_force_host_platform_device_count=8 --xla_backend_optimization_level=0"
)
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), f"o4a-jax-tests-{os.getuid()}")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` beside the checkout; tests that need it skip without it."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"reference data not found at {SHARED_DATA} (only in the dev workspace)")
    return SHARED_DATA


@pytest.fixture
def allow_rank_promotion():
    """MJX's own code relies on implicit rank promotion; its tests opt out of the error."""
    with jax.numpy_rank_promotion("allow"):
        yield
