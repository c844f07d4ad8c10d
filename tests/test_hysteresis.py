"""Prandtl–Ishlinskii operator: the properties the simulator and the length estimator rely on."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator.hysteresis import (
    PIModel,
    PIOperator,
    default_thresholds,
    fit_pi,
    pi_response,
    play_outputs,
    play_step,
)

MODEL = PIModel((0.0, 0.05, 0.1, 0.2, 0.3), (1.0, 0.8, 0.5, 0.3, 0.2), offset=0.5)


def _triangle(amplitudes, n_per_leg):
    """Piecewise-linear path 0 → a0 → a1 → ... with ``n_per_leg`` samples per leg."""
    pts = [0.0, *amplitudes]
    legs = [np.linspace(a, b, n_per_leg, endpoint=False) for a, b in zip(pts[:-1], pts[1:], strict=True)]
    return np.concatenate([*legs, [pts[-1]]])


def test_play_step_is_backlash():
    assert play_step(0.0, 0.0, 0.1) == 0.0  # inside the band: state kept
    assert play_step(0.5, 0.0, 0.1) == pytest.approx(0.4)  # dragged up
    assert play_step(-0.5, 0.0, 0.1) == pytest.approx(-0.4)  # dragged down


def test_streaming_equals_batch():
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.03, 500))
    op = PIOperator(MODEL, x_init=0.0)
    stream = np.array([op.update(v) for v in x])
    np.testing.assert_allclose(stream, pi_response(MODEL, x, x_init=0.0), atol=1e-12)


def test_rate_independence_time_warp():
    """The same path sampled at different rates (and time-warped) gives the same output at the same
    input values: only the sequence of extrema and the current input matter."""
    turning = [0.6, -0.2, 0.4, 0.1, 0.5]
    coarse = _triangle(turning, 20)
    fine = _triangle(turning, 500)
    # Time warp: resample the fine path at non-uniform "times", keeping every turning point.
    y_coarse = pi_response(MODEL, coarse, x_init=0.0)
    y_fine = pi_response(MODEL, fine, x_init=0.0)
    np.testing.assert_allclose(y_coarse[::20], y_fine[::500], atol=1e-12)
    # Continuous time warp: x(t) = path(s(t)), s monotone; compare at the path's knots.
    s = np.sort(np.random.default_rng(1).random(3000)) * (len(turning))
    s = np.concatenate([[0.0], s, np.arange(1, len(turning) + 1)])
    s.sort()
    knots = np.concatenate([[0.0], turning])
    warped = np.interp(s, np.arange(len(knots)), knots)
    y_warp = pi_response(MODEL, warped, x_init=0.0)
    at_knots = [np.flatnonzero(s == k)[0] for k in range(1, len(turning) + 1)]
    np.testing.assert_allclose(y_warp[at_knots], y_coarse[::20][1:], atol=1e-12)


def test_wiping_out_return_point_memory():
    """After a minor loop (0.5 → 0.3 → 0.5) closes, the output is back on the major branch."""
    major = _triangle([0.8], 400)  # 0 → 0.8
    with_minor = _triangle([0.5, 0.3, 0.5, 0.8], 200)
    y_major = pi_response(MODEL, major, x_init=0.0)
    y_minor = pi_response(MODEL, with_minor, x_init=0.0)
    assert y_minor[-1] == pytest.approx(y_major[-1], abs=1e-12)
    # Right where the minor loop closes (x back at 0.5) the output equals the branch value at 0.5.
    i_major = np.argmin(np.abs(major - 0.5))
    i_close = 3 * 200  # index where the third leg ends (x = 0.5 again)
    assert with_minor[i_close] == pytest.approx(0.5)
    assert y_minor[i_close] == pytest.approx(y_major[i_major], abs=1e-12)
    # Inside the loop the output differed (the loop is a real loop, not a line).
    i_mid_down = 200 + 100  # halfway down 0.5 → 0.3
    i_mid_up = 2 * 200 + 100  # halfway back up
    assert with_minor[i_mid_down] == pytest.approx(with_minor[i_mid_up])
    assert y_minor[i_mid_down] > y_minor[i_mid_up] + 1e-3


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=2, max_size=40),
       st.lists(st.floats(0, 0.5), min_size=1, max_size=6),
       st.lists(st.floats(0, 2), min_size=6, max_size=6))
def test_monotone_input_gives_monotone_output(values, r, w):
    model = PIModel(tuple(r), tuple(w[: len(r)]))
    start = np.random.default_rng(len(values)).normal(0, 0.3, 30)  # arbitrary history first
    rising = np.sort(np.asarray(values))
    for path in (rising, rising[::-1]):
        y = pi_response(model, np.concatenate([start, path]), x_init=0.0)[start.size:]
        d = np.diff(y)
        if path is rising:
            assert np.all(d >= -1e-12)
        else:
            assert np.all(d <= 1e-12)


def test_major_loop_is_a_loop_and_bounded_by_thresholds():
    x = np.concatenate([np.linspace(-1, 1, 200), np.linspace(1, -1, 200)])
    z = play_outputs(x, MODEL.thresholds, x_init=-1.0)
    assert np.all(np.abs(z - x[:, None]) <= np.asarray(MODEL.thresholds) + 1e-12)
    y = pi_response(MODEL, x, x_init=-1.0)
    up = np.interp(0.0, x[:200], y[:200])
    down = np.interp(0.0, x[200:][::-1], y[200:][::-1])
    # Half-gap of the fully saturated major loop is Σ w_i r_i.
    assert down - up == pytest.approx(2 * np.dot(MODEL.weights, MODEL.thresholds), rel=1e-6)


def test_identification_recovers_known_operator():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(0, 0.05, 3000))
    x = 0.8 * x / np.max(np.abs(x))
    r = default_thresholds(x, 6)
    truth = PIModel(tuple(r), (0.9, 0.0, 0.6, 0.3, 0.0, 0.2), offset=-0.25)
    y = pi_response(truth, x, x_init=0.0)
    fit = fit_pi(x, y, 6, x_init=0.0)
    np.testing.assert_allclose(fit.thresholds, truth.thresholds)
    np.testing.assert_allclose(fit.weights, truth.weights, atol=1e-8)
    assert fit.offset == pytest.approx(truth.offset, abs=1e-8)
    # With noise the weights stay non-negative and the fit is close.
    noisy = y + rng.normal(0, 0.01, y.size)
    fit2 = fit_pi(x, noisy, 6, x_init=0.0)
    assert min(fit2.weights) >= 0
    rmse = np.sqrt(np.mean((fit2.response(x, x_init=0.0) - y) ** 2))
    assert rmse < 0.005


def test_inverse_recovers_input():
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.normal(0, 0.05, 2000))
    y = pi_response(MODEL, x, x_init=0.0)
    inv = MODEL.inverse_operator(x_init=0.0)
    xr = np.array([inv.update(v) for v in y])
    np.testing.assert_allclose(xr, x, atol=1e-10)


def test_inverse_needs_linear_part():
    with pytest.raises(ValueError):
        PIModel((0.1, 0.2), (1.0, 1.0)).inverse()


def test_validation():
    with pytest.raises(ValueError):
        PIModel((0.1,), (1.0, 2.0))
    with pytest.raises(ValueError):
        PIModel((-0.1,), (1.0,))
    with pytest.raises(ValueError):
        PIOperator(MODEL, z0=[0.0])
