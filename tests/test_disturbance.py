"""Disturbances: the paper's formula, zero, and seeded noise."""

from __future__ import annotations

import numpy as np
import pytest

import nlinkbln as nb


def test_paper_formula() -> None:
    d = nb.Disturbance.paper()
    t = np.linspace(0, 20, 501)
    expected = 1.5 * (1 - np.exp(-0.28 * t)) * np.sin(0.5 * np.pi * t)
    out = d(t, 2)
    np.testing.assert_allclose(out, np.column_stack([expected, expected]), rtol=1e-14, atol=1e-15)
    assert out.shape == (501, 2)
    np.testing.assert_allclose(d(3.3, 2), d(np.array([3.3]), 2)[0])


def test_none_is_zero() -> None:
    np.testing.assert_array_equal(nb.Disturbance.none()(np.linspace(0, 5, 11), 3), 0.0)


def test_noise_is_seeded_and_held() -> None:
    a = nb.Disturbance.paper(noise_std=0.3, seed=7)
    b = nb.Disturbance.paper(noise_std=0.3, seed=7)
    c = nb.Disturbance.paper(noise_std=0.3, seed=8)
    t = np.linspace(0, 2, 4001)
    np.testing.assert_array_equal(a(t, 2, duration=2.0), b(t, 2, duration=2.0))
    assert not np.allclose(a(t, 2, duration=2.0), c(t, 2, duration=2.0))
    noise = a(t, 2, duration=2.0) - nb.Disturbance.paper()(t, 2)
    assert abs(noise.std() - 0.3) < 0.05
    # held over noise_dt = 1 ms: samples inside one interval are equal
    np.testing.assert_array_equal(noise[0], noise[1])


def test_bad_values() -> None:
    with pytest.raises(nb.ConfigurationError, match="noise_std must be >= 0"):
        nb.Disturbance(noise_std=-1.0)
    with pytest.raises(nb.ConfigurationError, match="rate must be >= 0"):
        nb.Disturbance(rate=-0.1)
    with pytest.raises(nb.ConfigurationError, match="noise_dt must be a finite number > 0"):
        nb.Disturbance(noise_dt=0.0)
