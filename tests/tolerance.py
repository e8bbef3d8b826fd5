"""A relative-or-absolute closeness assertion shared by the env tests."""

import numpy as np


def assert_close(actual, expected, tol, what):
    """|actual - expected| <= tol * max(1, |expected|) everywhere; the message names `what`."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    bound = tol * np.maximum(1.0, np.abs(expected))
    assert np.all(np.abs(actual - expected) <= bound), f"{what}: max |diff| {np.abs(actual - expected).max():.3g}"
