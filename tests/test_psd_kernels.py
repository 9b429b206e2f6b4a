"""Kernel table facts, degrees, auto sigma."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate._rbfinterp import _NAME_TO_MIN_DEGREE

from psdbake.errors import InputError
from psdbake.psd.kernels import KERNELS, auto_sigma, evaluate_kernel, resolve_degree


def test_min_degrees_match_scipy() -> None:
    for name, info in KERNELS.items():
        expected = _NAME_TO_MIN_DEGREE.get(info.scipy_name, -1) if info.scipy_name else -1
        assert info.min_degree == expected, name


def test_degree_resolution() -> None:
    assert resolve_degree("gaussian", None) == -1
    assert resolve_degree("thin_plate", None) == 1
    assert resolve_degree("cubic", 2) == 2
    with pytest.raises(InputError, match="degree >= 1"):
        resolve_degree("cubic", 0)
    with pytest.raises(InputError, match="unknown kernel"):
        resolve_degree("sinc", None)


def test_kernel_values() -> None:
    r = np.array([0.0, 0.5, 1.0, 2.0])
    np.testing.assert_allclose(evaluate_kernel("gaussian", r, 1.0), np.exp(-(r**2) / 2))
    w = evaluate_kernel("wendland", r, 1.0)
    assert w[0] == 1.0 and w[2] == 0.0 and w[3] == 0.0
    assert evaluate_kernel("thin_plate", np.array([0.0]), 1.0)[0] == 0.0


def test_auto_sigma() -> None:
    d = np.array([[0, 1, 2], [1, 0, 3], [2, 3, 0]], dtype=float)
    assert auto_sigma(d) == pytest.approx(2.0)
    with pytest.raises(InputError):
        auto_sigma(np.zeros((2, 2)))
    with pytest.raises(InputError):
        auto_sigma(np.zeros((1, 1)))
