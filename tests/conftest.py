"""Shared test set-up: JAX on the CPU, rank promotion is an error, compiled code is cached."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

from jaxcuts._config import enable_compilation_cache  # noqa: E402

enable_compilation_cache()

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENES = os.path.join(ROOT, "scenes")


def relative_luminance_error(approx, exact, floor: float = 0.0):
    """Per-pixel |Y - Y_exact| / Y_exact (signed too) over pixels with Y_exact > floor."""
    from jaxcuts import luminance

    ya = np.asarray(luminance(np.asarray(approx, np.float64)))
    ye = np.asarray(luminance(np.asarray(exact, np.float64)))
    keep = ye > floor
    signed = (ya[keep] - ye[keep]) / ye[keep]
    return np.abs(signed), signed


@pytest.fixture(scope="session")
def scenes_dir():
    return SCENES
