"""Strict defaults for the test suite: float64 and no implicit rank promotion."""

import os
from pathlib import Path

import jax
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
# The CLI's persistent compilation cache stays off in the tests run in-process (tests/test_cli.py checks it
# in a subprocess with its own folder): nothing is written to the user's cache.
os.environ["QUADJAX_NO_CACHE"] = "1"

SHARED = Path(os.environ.get("QUADJAX_SHARED", Path(__file__).resolve().parents[2] / "shared"))


@pytest.fixture
def shared_data() -> Path:
    """The folder of real Crazyflie data, or a skip when this checkout has none."""
    path = SHARED / "data"
    if not path.is_dir():
        pytest.skip(f"real-data folder {path} is absent (it ships beside the repository, not in it)")
    return path
