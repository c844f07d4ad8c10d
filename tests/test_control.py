"""PID + feedforward controller: limits, anti-windup, derivative on measurement, feedforward, loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator.control import (
    PAPER_KD,
    PAPER_KI,
    PAPER_KP,
    AntiWindup,
    Controller,
    ControllerConfig,
    ControlMode,
    Feedback,
    Sine,
    Step,
    Triangle,
    make_trajectory,
)
from actuator.model import DynamicModel

MODEL = DynamicModel()
#: The "real" actuator of the closed-loop tests: 10 % stiffer, 15 % weaker per MPa, x0 1 mm longer.
TRUE = DynamicModel(k_n_per_m=38.6 * 1.1, x0_mm=101.0, c_n_per_mpa=1.631 * 0.85)


def test_defaults_are_the_papers_gains_at_20_hz():
    cfg = ControllerConfig()
    assert (cfg.kp, cfg.ki, cfg.kd, cfg.rate_hz) == (PAPER_KP, PAPER_KI, PAPER_KD, 20.0)
    assert (cfg.kp, cfg.ki, cfg.kd) == (0.027, 0.001, 0.003)
    assert cfg.per_second() == pytest.approx((0.027, 0.02, 0.00015))
    assert ControllerConfig(mode="length", feedback="sensor").mode is ControlMode.LENGTH


@pytest.mark.parametrize("bad", [dict(kp=-1), dict(ki=math.nan), dict(rate_hz=0), dict(pressure_min_mpa=0.7),
                                 dict(pressure_max_mpa=math.inf), dict(tracking_gain=0),
                                 dict(derivative_smoothing=1.0), dict(mode="torque"), dict(load_n=math.nan)])
def test_config_is_validated(bad):
    with pytest.raises(ValueError):
        ControllerConfig(**bad)


def test_due_runs_at_20_hz_on_rig_time_and_resyncs_after_a_gap():
    c = Controller()
    ticks = []
    for t in np.arange(0, 1.0, 0.01):  # 100 Hz samples
        if c.due(t):
            c.update(t, 1.0, 1.0)
            ticks.append(round(t, 3))
    assert ticks == [round(0.05 * i, 3) for i in range(20)]
    assert c.due(5.0)  # after a gap: due once, not a burst
    c.update(5.0, 1.0, 1.0)
    assert not c.due(5.01) and c.due(5.05)


ANY_FLOAT = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True))


@given(setpoint=st.floats(-100, 100), measured=ANY_FLOAT, length=ANY_FLOAT,
       mode=st.sampled_from(list(ControlMode)), fb=st.sampled_from(list(Feedback)))
@settings(max_examples=300, deadline=None)
def test_output_is_always_finite_and_within_limits(setpoint, measured, length, mode, fb):
    c = Controller(ControllerConfig(mode=mode, feedback=fb, kp=5, ki=1, kd=5))
    for k in range(5):
        u = c.update(0.05 * k, setpoint, measured, length_mm=length, load_n=length)
        assert math.isfinite(u) and 0.0 <= u <= 0.65


def test_clamping_both_limits():
    c = Controller(ControllerConfig(pressure_min_mpa=0.05, pressure_max_mpa=0.5, feedforward=False, kp=1.0))
    assert c.update(0.0, 100.0, 0.0) == 0.5
    assert c.state.saturated
    assert c.update(0.05, -100.0, 0.0) == 0.05


@pytest.mark.parametrize("aw", list(AntiWindup))
def test_integral_does_not_grow_while_saturated(aw):
    cfg = ControllerConfig(feedforward=False, kp=0.01, ki=0.01, kd=0.0, anti_windup=aw)
    c = Controller(cfg)
    c.update(0.0, 1000.0, 0.0)  # huge error: saturated at once
    i0 = c.integral_mpa
    for k in range(1, 400):
        assert c.update(0.05 * k, 1000.0, 0.0) == cfg.pressure_max_mpa
    assert c.integral_mpa <= max(i0, 0.0) + 1e-12 + (cfg.pressure_max_mpa if aw is AntiWindup.BACK_CALCULATION
                                                     else 0.0)
    assert abs(c.integral_mpa) <= cfg.pressure_max_mpa - cfg.pressure_min_mpa
    # Coming out of saturation: the command leaves the limit as soon as the error reverses.
    u = c.update(20.0, 0.0, 1.0)
    assert u < cfg.pressure_max_mpa


def test_no_windup_compared_with_a_naive_integrator():
    """After a long saturated phase the anti-windup loop recovers far faster than without it."""
    def recover_ticks(anti_windup: bool) -> int:
        cfg = ControllerConfig(mode="force", feedback="sensor", kp=0.2, ki=0.05, kd=0.0, feedforward=False)
        c = Controller(cfg)
        integral = 0.0
        y, p = 0.0, 0.0
        for k in range(600):
            sp = 5.0 if k < 300 else 0.5  # 5 N is unreachable (max 0.65 MPa · 1.631 N/MPa)
            if anti_windup:
                p = c.update(0.05 * k, sp, y)
            else:
                e = sp - y
                integral += cfg.ki * e
                p = min(max(cfg.kp * e + integral, 0.0), 0.65)
            y = MODEL.c_n_per_mpa * p
            if k >= 300 and abs(y - sp) < 0.05:
                return k - 300
        return 10**6

    assert recover_ticks(True) < 100
    assert recover_ticks(False) > 5 * recover_ticks(True)


def test_derivative_on_measurement_no_kick_on_setpoint_step():
    cfg = ControllerConfig(feedforward=False, kp=0.0, ki=0.0, kd=1.0, pressure_min_mpa=-1, pressure_max_mpa=1)
    c = Controller(cfg)
    c.update(0.0, 0.0, 0.2)
    u = c.update(0.05, 0.5, 0.2)  # setpoint steps, measurement constant
    assert u == 0.0 and c.state.d_mpa == 0.0
    u = c.update(0.10, 0.5, 0.3)  # measurement rises by 0.1: D opposes it
    assert u == pytest.approx(-0.1)
    # LENGTH mode: more pressure shortens, so a rising length asks for more pressure.
    c = Controller(cfg.with_(mode=ControlMode.LENGTH))
    c.update(0.0, 100.0, 120.0)
    assert c.update(0.05, 100.0, 120.1) == pytest.approx(0.1)


def test_missing_measurement_holds_integral_and_skips_p_and_d():
    c = Controller(ControllerConfig(feedforward=False, kp=0.1, ki=0.01, kd=0.1))
    c.update(0.0, 1.0, 0.5)
    c.update(0.05, 1.0, 0.5)
    i = c.integral_mpa
    u = c.update(0.10, 1.0, float("nan"))
    assert u == pytest.approx(i) and c.integral_mpa == i and c.missing_measurements == 1
    assert c.update(0.15, 1.0, None) == pytest.approx(i)


def test_setpoint_must_be_finite():
    with pytest.raises(ValueError):
        Controller().update(0.0, float("nan"), 1.0)


def test_feedforward_is_exact_on_the_linear_model():
    # FORCE (isometric): the open-loop command makes the model produce exactly the setpoint.
    c = Controller(ControllerConfig(mode="force", feedback="open_loop", dynamic=MODEL))
    for f_ref, x in [(0.5, 110.0), (1.0, 120.0), (1.2, 105.0)]:
        u = c.update(0.0, f_ref, None, length_mm=x)
        assert MODEL.force_n(x, u) == pytest.approx(f_ref, abs=1e-12)
    # LENGTH (isotonic) with load W: the model settles at exactly the setpoint length.
    c = Controller(ControllerConfig(mode="length", feedback="open_loop", dynamic=MODEL, load_n=1.5))
    for x_ref in (115.0, 125.0, 135.0):
        u = c.update(0.0, x_ref, None)
        assert MODEL.length_mm(1.5, u) == pytest.approx(x_ref, abs=1e-9)
    # A closed loop on the exact (static) model, started at the feedforward, has nothing to correct.
    c = Controller(ControllerConfig(mode="force", feedback="sensor", dynamic=MODEL, fixed_length_mm=110.0))
    p = c.feedforward(0.9, length_mm=110.0)
    for k in range(50):
        p = c.update(0.05 * k, 0.9, MODEL.force_n(110.0, p))
        assert c.state.error == pytest.approx(0.0, abs=1e-12)
    assert c.integral_mpa == pytest.approx(0.0, abs=1e-12)


def simulate(cfg: ControllerConfig, ref, *, seconds=60.0, tau_s=0.15, x_fixed=110.0, load_n=1.2, plant=TRUE):
    """First-order pressure lag (valve + volume) driving the static actuator ``plant``; RMSE after 20 s."""
    c = Controller(cfg)
    dt, p, u, errs = 0.005, 0.0, 0.0, []
    for i in range(int(seconds / dt)):
        t = i * dt
        y = plant.force_n(x_fixed, p) if cfg.mode is ControlMode.FORCE else plant.length_mm(load_n, p)
        if c.due(t):
            u = c.update(t, float(ref(t)), y, length_mm=x_fixed, load_n=load_n)
        p += dt / tau_s * (u - p)
        if t > 20:
            errs.append(float(ref(t)) - y)
    return math.sqrt(float(np.mean(np.square(errs))))


@pytest.mark.parametrize("mode", ["force", "length"])
def test_closed_loop_converges_on_a_first_order_plant(mode):
    cfg = ControllerConfig.matched(mode, feedback="sensor", fixed_length_mm=110.0, load_n=1.2)
    target = 0.9 if mode == "force" else 125.0
    c = Controller(cfg)
    p, u = 0.0, 0.0
    for i in range(int(30 / 0.005)):
        t = i * 0.005
        y = TRUE.force_n(110.0, p) if mode == "force" else TRUE.length_mm(1.2, p)
        if c.due(t):
            u = c.update(t, target, y)
        p += 0.005 / 0.15 * (u - p)
    tol = 0.002 if mode == "force" else 0.05
    assert abs(y - target) < tol  # the integral removes the model mismatch


@pytest.mark.parametrize("mode", ["force", "length"])
def test_table1_strategies_feedback_beats_open_loop_and_more_so_at_low_frequency(mode):
    offset, amp = (0.9, 0.3) if mode == "force" else (115.0, 10.0)
    gains = {}
    for f in (0.05, 0.2):
        ref = Sine(f, amp, offset)
        ol = simulate(ControllerConfig(mode=mode, feedback="open_loop"), ref)
        fb = simulate(ControllerConfig(mode=mode, feedback="sensor"), ref)
        gains[f] = 1 - fb / ol
    assert gains[0.05] > 0.3 and gains[0.2] > 0.3
    assert gains[0.05] > gains[0.2]


def test_trajectories():
    s = Sine(0.2, 2.0, 1.0)
    t = np.array([0.0, 1.25, 2.5, 3.75])
    np.testing.assert_allclose(s(t), [1.0, 3.0, 1.0, -1.0], atol=1e-12)
    tri = Triangle(0.2, 2.0, 1.0)
    np.testing.assert_allclose(tri(t), [1.0, 3.0, 1.0, -1.0], atol=1e-12)
    assert tri(0.625) == pytest.approx(2.0)  # linear between peaks (a sine would be 1 + 2 sin(π/4))
    st_ = Step(0.5, 1.0, start_s=2.0)
    assert st_(1.99) == 1.0 and st_(2.0) == 1.5 and st_(100.0) == 1.5
    sq = Step(0.5, 1.0, frequency_hz=1.0)
    np.testing.assert_allclose(sq(np.array([0.1, 0.6, 1.1])), [1.5, 1.0, 1.5])
    assert Sine(1.0, 1.0, 5.0, start_s=10.0)(3.0) == 5.0
    assert isinstance(make_trajectory("triangle", 0.05, 1.0), Triangle)
    assert make_trajectory("step", 0.0, 1.0)(0.0) == 1.0
    with pytest.raises(ValueError):
        make_trajectory("saw", 1.0, 1.0)
    with pytest.raises(ValueError):
        Sine(-1.0, 1.0)
