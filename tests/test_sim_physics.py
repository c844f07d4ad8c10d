"""Simulated FR-PTCA rig physics: limits, monotonic responses, paper magnitudes, determinism,
crosstalk, sensors and fixtures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator.model import inductance_uh
from actuator.protocol import inductance_uh_from_code
from sim.datasets import isobaric
from sim.physics import SHAPE_MAX, Actuator, InductanceParams, Valve, inductance_scalar, load_params, true_inductance_uh
from sim.plant import PlantGroup, RigConfig, RigPlant
from sim.sensors import ldc_code_from_uh
from sim.tune import inductance_fit, linear_fit
from tests.synthetic import P_DEMO

PARAMS = load_params()
#: the model-form error in full (``--model-form 1``, the pooled-fit amplitude): the invariants of the truth are
#: checked here, where they can fail; the default sample has none (docs/sim.md, *The default budget*)
POOLED = PARAMS.with_model_form(1.0)


def _act(x0=100.0, params=POOLED):
    return Actuator(params.force, params.inductance, x0_mm=x0)


def test_default_inductance_is_p_demo():
    np.testing.assert_allclose(PARAMS.inductance.p, P_DEMO)


@pytest.mark.parametrize("f", [0.0, 1e-12, 0.3, 1.0, 2.2, 3.5, 4.6, 10.0])
@pytest.mark.parametrize("p", [0.0, 0.2, 0.65, 0.9])
def test_scalar_inductance_matches_model(f, p):
    assert inductance_scalar(P_DEMO, f, p) == pytest.approx(float(inductance_uh(P_DEMO, f, p)), abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(40, 200), st.floats(0, 0.9)), min_size=1, max_size=50))
def test_force_is_never_negative_and_finite(path):
    a = _act()
    for x, p in path:
        f = a.step(x, p)
        assert f >= 0.0 and math.isfinite(f) and math.isfinite(a.inductance_uh)


@pytest.mark.parametrize("x_frac", [1.0, 1.2, 1.45, 1.7])
def test_more_pressure_more_force_no_pressure_hysteresis(x_frac):
    """At a fixed length force rises with pressure and the down sweep retraces the up sweep (Fig. 4b)."""
    a = _act()
    for x in np.linspace(100, 100 * x_frac, 50):  # some length history first
        a.step(x, 0.0)
    ps = np.linspace(0, 0.66, 34)
    up = np.array([a.step(100 * x_frac, p) for p in ps])
    down = np.array([a.step(100 * x_frac, p) for p in ps[::-1]])[::-1]
    assert np.all(np.diff(up) > 0)
    np.testing.assert_allclose(up, down, atol=1e-12)
    slope = np.polyfit(ps, up, 1)[0]
    assert slope == pytest.approx(PARAMS.force.c_n_per_mpa, rel=1e-6)


def test_force_length_loop_is_clear():
    """Loading force exceeds unloading force at the same length (Fig. 4a), by a few tenths of a N."""
    a = _act()
    xs = np.linspace(100, 170, 200)
    for _ in range(2):
        up = np.array([a.step(x, 0.3) for x in xs])
        down = np.array([a.step(x, 0.3) for x in xs[::-1]])[::-1]
    mid = len(xs) // 2
    assert 0.2 < up[mid] - down[mid] < 0.6  # unloading branch below (energy dissipated)
    assert np.all(np.diff(up) >= 0) and np.all(np.diff(down) >= 0)  # monotone in length


def test_inductance_length_hysteresis_stronger_than_inductance_force():
    """Fig. 5c vs 5a: L against length is strongly hysteretic, L against force only slightly."""
    a = _act()
    xs = np.linspace(100, 170, 300)
    for _ in range(2):
        up = [(a.step(x, 0.2), a.inductance_uh) for x in xs]
        down = [(a.step(x, 0.2), a.inductance_uh) for x in xs[::-1]][::-1]
    f_up, l_up = np.array(up).T
    f_dn, l_dn = np.array(down).T
    gap_len = np.max(np.abs(l_up - l_dn))  # same length
    grid = np.linspace(max(f_up.min(), f_dn.min()), min(f_up.max(), f_dn.max()), 50)
    gap_force = np.max(np.abs(np.interp(grid, f_up, l_up) - np.interp(grid, f_dn, l_dn)))  # same force
    assert gap_len > 3 * gap_force
    assert 0.005 < gap_force < 0.05


def test_free_length_is_zero_force():
    a = _act()
    for p in (0.0, 0.3, 0.65):
        x = a.free_length_mm(p)
        a.reset(x, p)
        assert a.force_n == pytest.approx(0.0, abs=1e-6)
        a.reset(x + 5, p)
        assert a.force_n > 0.05


@pytest.fixture(scope="module")
def iso50():
    """The paper's isobaric protocol at 50 Hz, seed 0 (what ``ptca sim dataset isobaric --rate-hz 50``
    writes)."""
    return isobaric(rate_hz=50.0, seed=0)


def test_paper_magnitudes_from_isobaric_protocol(iso50):
    """The isobaric data set fitted with Eq. 1 gives the paper's k and c; peak force ≈ 4.6 N."""
    k, c, fmax = linear_fit(iso50.columns)
    assert k == pytest.approx(38.6, rel=0.03)
    assert c == pytest.approx(1.631, rel=0.03)
    assert fmax == pytest.approx(4.6, abs=0.1)
    assert iso50.columns["force_N"].min() >= -0.05  # load-cell noise only


def test_calibration_fit_statistics_match_paper():
    """On the pooled-fit budget (``sim/data/ldc_pooled_fit.json``, the model-form error in full: what
    ``python -m sim.tune inductance`` tuned the amplitude on) ptca's own calibration of L(F, P) on the isobaric
    set scores R² ≈ 0.96, RMSE ≈ 0.03 µH (paper: 0.9591, 0.0294 µH, a fit pooled over 27 samples); the
    remaining misfit is LDC noise/drift plus the model-form error.  (Before: the true p was checked against
    0.94 < R² < 0.98 with the sinusoidal ripple.)"""
    from sim.physics import pooled_ldc

    col = isobaric(rate_hz=50.0, seed=0, ldc=pooled_ldc(), model_form=1.0).columns
    r2, rmse = inductance_fit(col)
    assert 0.95 <= r2 <= 0.97
    assert 0.025 <= rmse <= 0.04
    # Without the model-form error (noise and drift only) the model fits clearly better.
    m = np.isfinite(col["force_N"])
    resid = inductance_uh(P_DEMO, col["force_N"][m], col["pressure_MPa"][m]) - col["inductance_uH"][m]
    assert np.sqrt(np.mean(resid**2)) > rmse  # the true p is not the best 10-parameter fit


def test_default_sample_fits_to_its_white_noise(iso50):
    """The default sample has no model-form error and no drift (docs/sim.md, *The default budget*): ptca's
    calibration of its isobaric set leaves about the LDC's white noise (0.009 µH, plus the residual L–F
    hysteresis and the spikes the robust loss discounts), R² above 0.99."""
    r2, rmse = inductance_fit(iso50.columns)
    noise = PARAMS.sensors["ldc1614"]["noise_uh"]
    assert r2 > 0.99 and noise <= rmse <= 2.0 * noise, (r2, rmse)


# ---- invertibility of the true inductance (one peak of L(F) at every pressure) --------------------
PRESSURES = np.linspace(0.0, 0.65, 14)
OMEGA_F = np.linspace(0.0, 4.6, 4601)  # 1 mN grid over Ω_F


def _sign_changes(dl: np.ndarray) -> int:
    s = np.sign(dl[dl != 0.0])
    return int(np.count_nonzero(s[1:] != s[:-1]))


@pytest.mark.parametrize("p_mpa", PRESSURES)
def test_true_inductance_is_unimodal_in_force(p_mpa):
    """At constant pressure ∂L_true/∂F changes sign exactly once over Ω_F = [0, 4.6] N: one peak, so
    the sensor is invertible on each side of it (paper Sec. IV-B: deterministic L–F)."""
    for ip in (PARAMS.inductance, POOLED.inductance):
        lt = true_inductance_uh(ip, OMEGA_F, p_mpa)
        assert _sign_changes(np.diff(lt)) == 1
        assert 1.5 < OMEGA_F[np.argmax(lt)] < 3.5


@pytest.mark.parametrize("p_mpa", PRESSURES)
def test_model_form_error_is_low_frequency_with_small_slope(p_mpa):
    """The part of the truth the model with the true p does not represent is smooth (its slope changes
    sign at most once over Ω_F) and its slope is ≤ 25 % of ∂L_true/∂F outside ±0.3 N of the peak."""
    lt = true_inductance_uh(POOLED.inductance, OMEGA_F, p_mpa)
    err = lt - inductance_uh(P_DEMO, OMEGA_F, p_mpa)
    derr, dl = np.gradient(err, OMEGA_F), np.gradient(lt, OMEGA_F)
    away = np.abs(OMEGA_F - OMEGA_F[np.argmax(lt)]) > 0.3
    assert np.all(np.abs(derr[away]) <= 0.25 * np.abs(dl[away]))
    assert _sign_changes(np.diff(err)) <= 1


def test_model_form_error_exists_and_is_bounded():
    """The model-form error is there at ``--model-form 1`` (the pooled fit statistics need it), absent by
    default, and its slope ratio is capped."""
    err = np.array([true_inductance_uh(POOLED.inductance, OMEGA_F, p) - inductance_uh(P_DEMO, OMEGA_F, p)
                    for p in PRESSURES])
    assert 0.02 < np.max(np.abs(err)) < 0.2
    none = np.array([true_inductance_uh(PARAMS.inductance, OMEGA_F, p) - inductance_uh(P_DEMO, OMEGA_F, p)
                     for p in PRESSURES])
    assert PARAMS.inductance.model_form == 0.0 and np.max(np.abs(none)) < 1e-12
    assert abs(PARAMS.inductance.shape_cubic) <= SHAPE_MAX and abs(POOLED.inductance.shape_a3) <= SHAPE_MAX
    assert PARAMS.inductance.ripple_amplitude_uh == 0.0  # the former ripple made L(F) multimodal
    with pytest.raises(ValueError):
        InductanceParams(shape_cubic=SHAPE_MAX + 0.01)
    with pytest.raises(ValueError, match="model_form"):
        InductanceParams(shape_cubic=0.15, model_form=2.0)  # 0.3 > SHAPE_MAX
    with pytest.raises(ValueError, match="model_form"):
        InductanceParams(model_form=float("nan"))
    with pytest.raises(ValueError):
        InductanceParams(residual_lag_n=0.5, residual_play_threshold_n=0.4)


def test_actuator_inductance_is_static_curve_after_reset():
    a = _act()
    for x, p in [(100.0, 0.0), (130.0, 0.3), (160.0, 0.65), (150.0, 0.1)]:
        a.reset(x, p)
        assert a.inductance_uh == pytest.approx(
            float(true_inductance_uh(POOLED.inductance, a.force_n, p)), abs=1e-12)


def _branches(a, p_mpa, f_top, cycles=2, step_mm=0.02):
    """Load from the free length until F ≥ f_top, unload back; (F, L) arrays per branch."""
    x_free = a.free_length_mm(p_mpa)
    a.reset(x_free, p_mpa)
    out = []
    for _ in range(cycles):
        up, x = [(a.force_n, a.inductance_uh)], x_free
        while a.force_n < f_top:
            x += step_mm
            a.step(x, p_mpa)
            up.append((a.force_n, a.inductance_uh))
        dn = []
        for xx in np.arange(x, x_free - step_mm, -step_mm):
            a.step(xx, p_mpa)
            dn.append((a.force_n, a.inductance_uh))
        out += [np.array(up).T, np.array(dn).T]
    return out


def _branch_sign_changes(f, ind):
    df, dl = np.diff(f), np.diff(ind)
    m = df != 0.0  # slack (F = 0) steps carry no slope
    return _sign_changes(dl[m] / df[m])


@pytest.mark.parametrize("p_mpa", [0.0, 0.2, 0.4, 0.65])
def test_inductance_branches_have_one_extremum(p_mpa):
    """With the residual L–F hysteresis, the loading and the unloading branch over Ω_F (driven
    through length, as on the rig) each still have exactly one extremum in force."""
    a = _act()
    for f, ind in _branches(a, p_mpa, 4.6):
        assert f.max() >= 4.6 and f.min() <= 0.01
        assert _branch_sign_changes(f, ind) == 1


@pytest.mark.parametrize("p_mpa", [0.0, 0.4])
@pytest.mark.parametrize("dfr", [-0.6, -0.3, -0.1, 0.1, 0.3, 0.6])
def test_partial_cycles_near_the_peak_add_no_extremum(p_mpa, dfr):
    """Reversing just before or after the peak: no branch has more than one extremum (the hysteresis
    lags the force the inductance follows; it never adds a slope of its own)."""
    lt = true_inductance_uh(POOLED.inductance, OMEGA_F, p_mpa)
    f_top = OMEGA_F[np.argmax(lt)] + dfr
    for f, ind in _branches(_act(), p_mpa, f_top, cycles=3):
        assert _branch_sign_changes(f, ind) <= 1


def test_stiffness_scales_with_initial_length():
    """k ∝ 1/x0, c independent of x0 (documented scaling)."""
    ds = isobaric(x0_mm=160.0, rate_hz=10.0, levels_mpa=[0.0, 0.2, 0.4, 0.6], cycles=1)
    k, c, _ = linear_fit(ds.columns, x0_mm=160.0)
    ref = isobaric(x0_mm=100.0, rate_hz=10.0, levels_mpa=[0.0, 0.2, 0.4, 0.6], cycles=1)
    k_ref, c_ref, _ = linear_fit(ref.columns)
    assert k * 160 == pytest.approx(k_ref * 100, rel=0.03)
    assert c == pytest.approx(c_ref, rel=0.03)


# ---- valve ---------------------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1, 2)),
                min_size=1, max_size=30))
def test_valve_output_stays_in_range(cmds):
    v = Valve(PARAMS.valve, 0.002)
    for c in cmds:
        sp = v.command(c)
        assert 0.0 <= sp <= 0.9
        for _ in range(20):
            p = v.step()
            assert 0.0 <= p <= 0.9 + 1e-12


def test_valve_quantisation_dead_time_and_lag():
    dt = 0.001
    v = Valve(PARAMS.valve, dt)
    sp = v.command(0.5)
    assert sp == pytest.approx(round(0.5 / 0.9 * 1023) / 1023 * 0.9)
    n_dead = round(PARAMS.valve.dead_time_s / dt)
    out = [v.step() for _ in range(2000)]
    assert all(p == 0.0 for p in out[:n_dead])
    assert out[n_dead] > 0.0
    i63 = next(i for i, p in enumerate(out) if p >= sp * (1 - math.exp(-1)))
    assert (i63 - n_dead + 1) * dt == pytest.approx(PARAMS.valve.tau_fill_s, abs=2 * dt)
    assert out[-1] == pytest.approx(sp, abs=1e-6)


def test_rig_clamps_to_pressure_limit():
    plant = RigPlant(RigConfig(pressure_limit_mpa=0.6))
    applied, clamped = plant.set_pressure(0.85)
    assert clamped and applied <= 0.6
    applied, clamped = plant.set_pressure(float("nan"))
    assert clamped and applied == 0.0


# ---- determinism ---------------------------------------------------------------------------------
def _run(cfg, n=3000):
    plant = RigPlant(cfg)
    plant.set_pressure(0.4)
    if cfg.fixture == "isobaric":
        plant.set_stage(150.0, 20.0)
    return [plant.step().as_dict() for _ in range(n)]


@pytest.mark.parametrize("fixture", ["isometric", "isobaric", "isotonic"])
def test_same_seed_same_run(fixture):
    cfg = RigConfig(fixture=fixture, seed=7, ldc_spike_prob=0.01, perturb=fixture == "isotonic")
    a, b = _run(cfg), _run(cfg)
    assert a == b
    c = _run(RigConfig(fixture=fixture, seed=8, ldc_spike_prob=0.01, perturb=fixture == "isotonic"))
    assert [r["ldc_code"] for r in a] != [r["ldc_code"] for r in c]
    assert [r["true_force_n"] for r in a] == [r["true_force_n"] for r in c] or fixture == "isotonic"


# ---- crosstalk -----------------------------------------------------------------------------------
def _cfgs(n=3):
    return [RigConfig(id=f"a{i}", seed=10 + i, fixture="isobaric") for i in range(n)]


def _drive(plants):
    for i, p in enumerate(plants):
        p.set_pressure(0.2 * i)
        p.set_stage(110.0 + 20 * i, 20.0)


def _group_and_solo(m):
    group = PlantGroup.from_configs(_cfgs(), m)
    solo = [RigPlant(c) for c in _cfgs()]
    _drive(group.plants)
    _drive(solo)
    return group, solo


def test_zero_crosstalk_is_independent_rigs():
    group, solo = _group_and_solo(np.zeros((3, 3)))
    for _ in range(1500):
        g = group.step()
        s = [p.step() for p in solo]
        assert [r.as_dict() for r in g] == [r.as_dict() for r in s]


def test_known_crosstalk_offset_equals_m_times_delta_l():
    m = np.array([[0.0, 0.02, -0.01], [0.03, 0.0, 0.0], [0.0, 0.05, 0.0]])
    group, solo = _group_and_solo(m)
    for _ in range(1500):
        g = group.step()
        s = [p.step() for p in solo]
    dl = np.array([p.actuator.inductance_uh - p.actuator.rest_inductance_uh for p in solo])
    assert np.any(np.abs(dl) > 0.05)
    sensed = np.array([r.sensed_inductance_uh for r in g])
    true = np.array([r.true_inductance_uh for r in s])
    np.testing.assert_allclose(sensed - true, m @ dl, atol=1e-12)
    # Same noise streams: the measured (LDC) difference is M·ΔL up to code quantisation.
    meas = np.array([r.inductance_uh for r in g]) - np.array([r.inductance_uh for r in s])
    np.testing.assert_allclose(meas, m @ dl, atol=1e-5)


def test_crosstalk_matrix_validation():
    with pytest.raises(ValueError):
        PlantGroup.from_configs(_cfgs(2), np.eye(2))
    with pytest.raises(ValueError):
        PlantGroup.from_configs(_cfgs(2), np.zeros((3, 3)))


# ---- sensors and fixtures ------------------------------------------------------------------------
@pytest.mark.parametrize("l_uh", [5.0, 9.7, 10.0, 10.5, 20.0])
def test_ldc_code_round_trip(l_uh):
    code = ldc_code_from_uh(l_uh, 40e6, 330.0)
    assert 0 < code < (1 << 28)
    assert inductance_uh_from_code(code, 40e6, 330.0) == pytest.approx(l_uh, abs=2e-5)


def test_ldc_noise_spikes_and_quantisation():
    plant = RigPlant(RigConfig(fixture="isometric", ldc_spike_prob=0.01, seed=3))
    rs = [plant.step() for _ in range(5000)]
    err = np.array([r.inductance_uh - r.true_inductance_uh for r in rs])
    spikes = np.array([r.spike for r in rs])
    assert 20 < spikes.sum() < 100
    assert np.all(np.abs(err[spikes]) > 0.2)
    ldc = PARAMS.sensors["ldc1614"]  # (was pinned to < 0.02 µH when the white noise was 0.004 µH)
    assert 0.7 * ldc["noise_uh"] < np.std(err[~spikes]) < 1.5 * ldc["noise_uh"] + ldc["drift_sigma_uh"]
    assert all(isinstance(r.ldc_code, int) and r.ldc_code < (1 << 28) for r in rs)


@pytest.mark.parametrize("sps", [10, 80])
def test_hx711_sample_and_hold(sps):
    plant = RigPlant(RigConfig(loadcell_sps=sps, seed=1))
    plant.set_stage(170.0, 20.0)
    vals = [plant.step().force_n for _ in range(1000)]  # 2 s at 500 Hz
    changes = sum(1 for a, b in zip(vals, vals[1:], strict=False) if a != b)
    assert abs(changes - 2 * sps) <= 2


def test_absent_sensors_give_nan():
    plant = RigPlant(RigConfig(fixture="isotonic", loadcell=False, laser=False, ldc=False))
    r = plant.step()
    assert math.isnan(r.force_n) and math.isnan(r.length_mm) and r.ldc_code == 0
    assert math.isnan(r.inductance_uh)
    assert r.true_force_n > 0


def test_stage_speed_limit():
    plant = RigPlant(RigConfig(fixture="isobaric"))
    plant.set_stage(170.0, 1000.0)  # asks for more than the limit
    xs = [plant.step().true_length_mm for _ in range(3000)]
    assert np.max(np.diff(xs)) <= 20.0 * plant.dt_s + 1e-9
    assert xs[-1] == pytest.approx(170.0)


def test_isometric_length_is_fixed():
    plant = RigPlant(RigConfig(fixture="isometric", length_mm=130.0))
    with pytest.raises(ValueError):
        plant.set_stage(150.0)
    plant.set_pressure(0.6)
    rs = [plant.step() for _ in range(500)]
    assert {r.true_length_mm for r in rs} == {130.0}
    assert rs[-1].true_force_n > rs[0].true_force_n


def test_isotonic_force_balance_and_perturbation():
    cfg = RigConfig(fixture="isotonic", mass_kg=0.2, perturb=True, seed=5)
    plant = RigPlant(cfg)
    plant.set_pressure(0.3)
    rs = [plant.step() for _ in range(500 * 60)]
    ev = plant.fixture.events
    assert len(ev) >= 5
    # Well after each event (3 s), force balances the hanging weight.
    for (t_ev, extra), nxt in zip(ev, [*ev[1:], (math.inf, 0)], strict=True):
        t_check = t_ev + 3.0
        if t_check < nxt[0] and t_check < rs[-1].t_s:
            r = rs[int(t_check / plant.dt_s)]
            assert r.true_force_n == pytest.approx((0.2 + extra) * 9.81, rel=0.02)
    xs = np.array([r.true_length_mm for r in rs])
    assert np.all(np.isfinite(xs)) and xs.min() > 50 and xs.max() < 200
    assert np.all(np.isfinite([r.length_mm for r in rs]))  # laser on by default for isotonic
