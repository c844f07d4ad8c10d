"""The passage check's shape test (actuator.passage_shape): against a brute-force reference, and on readings
whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares, minimize

from actuator.model import dinductance_dforce, inductance_and_slope, inductance_uh, lambdas
from actuator.observer import peak_force_n
from actuator.passage_shape import shape_costs
from tests.synthetic import P_DEMO

SIG = 0.01  # µH
LO, HI = 0.0, 4.6
Q = 1.0 / 3.0  # N/s²: q_e of the calibrated default (q = 1 N/s², passage_accel_fraction 1/3)


def _lams(pres: float, n: int) -> np.ndarray:
    """λ1..λ5 at ``pres`` (the n is the tests' own bookkeeping: the references index it per sample)."""
    return np.tile(np.asarray(lambdas(P_DEMO, pres), float), (n, 1))


def _peak(pres: float) -> float:
    lam = lambdas(P_DEMO, pres)
    return peak_force_n(lam[1], lam[2], lam[3])


def _readings(force_n: np.ndarray, pres: float, seed: int, spikes: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lv = inductance_uh(P_DEMO, force_n, pres) + rng.normal(0.0, SIG, force_n.size)
    if spikes:
        lv[rng.choice(force_n.size, spikes, replace=False)] += 0.3
    return lv


def _reference(t, lv, lams, entry, fpk, q=None) -> tuple[float, float]:
    """The same costs by brute force: a 36³ grid over (f0, f_mid, f_end) within each hypothesis's bounds, then
    Nelder–Mead from the best grid point (clipped into the bounds)."""
    s = (t - t[0]) / (t[-1] - t[0])
    b = np.stack([(1 - s) * (1 - 2 * s), 4 * s * (1 - s), s * (2 * s - 1)], axis=1)
    l1, l2, l3, l4, l5 = lams[0]
    span = t[-1] - t[0]

    def cost(x):
        f = np.maximum(b @ x, 1e-6)
        r = (l1 * f ** l2 * np.exp(l3 * f ** l4) + l5 - lv) / SIG
        c = 0.5 * np.sum(9.0 * 2.0 * (np.sqrt(1.0 + (r / 3.0) ** 2) - 1.0))  # soft-L1 at 3 σ
        if q is not None:
            a = (4 * x[0] - 8 * x[1] + 4 * x[2]) / span ** 2
            c += 0.5 * a * a * span / q ** 2
        return c

    ent = (LO, fpk) if entry == 1 else (fpk, HI)
    other = (fpk, HI) if entry == 1 else (LO, fpk)
    out = []
    for end in (ent, other):
        lb, ub = np.array([ent[0], LO, end[0]]), np.array([ent[1], HI, end[1]])
        grid = [np.linspace(lb[i], ub[i], 36) for i in range(3)]
        x = np.stack(np.meshgrid(*grid, indexing="ij"), -1).reshape(-1, 3)
        f = np.maximum(x @ b.T, 1e-6)  # (m, n)
        r = (l1 * f ** l2 * np.exp(l3 * f ** l4) + l5 - lv) / SIG
        c = 0.5 * np.sum(18.0 * (np.sqrt(1.0 + (r / 3.0) ** 2) - 1.0), axis=1)
        if q is not None:
            a = (4 * x[:, 0] - 8 * x[:, 1] + 4 * x[:, 2]) / span ** 2
            c += 0.5 * a * a * span / q ** 2
        x0 = x[np.argmin(c)]
        res = minimize(lambda z, lb=lb, ub=ub: cost(np.clip(z, lb, ub)), x0, method="Nelder-Mead",
                       options={"xatol": 1e-7, "fatol": 1e-7, "maxiter": 4000})
        out.append(min(float(res.fun), float(c.min())))
    return out[0], out[1]


@pytest.mark.parametrize("case", ["cross", "turn", "cross-falling", "spikes"])
@pytest.mark.parametrize("prior", [False, True])
def test_shape_costs_equal_a_brute_force_reference(case, prior):
    pres = 0.3
    fpk = _peak(pres)
    t = np.arange(300) * 0.01
    tau = t - 1.5
    if case == "turn":
        force = fpk - 0.05 - 0.15 * tau ** 2
    elif case == "cross-falling":  # coming down through the peak, from the falling side
        force = fpk - 0.5 * tau
    else:
        force = fpk + 0.5 * tau + 0.05 * tau ** 2
    entry = -1 if case == "cross-falling" else 1
    lv = _readings(force, pres, seed=3, spikes=3 if case == "spikes" else 0)
    lams = _lams(pres, t.size)
    q = Q if prior else None
    got = shape_costs(t, lv, lams[0], entry, fpk, LO, HI, SIG, accel_std_n_per_s2=q)
    ref = _reference(t, lv, lams, entry, fpk, q)
    # the library finds each hypothesis's global minimum: never worse than the reference, and not better
    # than it by more than the reference's own polish tolerance
    for g, r in zip(got, ref, strict=True):
        assert g <= r + 1e-3
        assert g >= r - 0.05


@pytest.mark.parametrize("seed", range(4))
def test_the_shape_tells_an_accelerating_crossing_from_a_turnaround(seed):
    """The failure the shape test was added for: a force crossing the peak while accelerating (a stiffening
    actuator on a constant-speed stage: 0.5 N/s, + 0.14 N/s²), against a turnaround 0.1 N below the peak.  Both
    give readings that rise to about the peak's height and fall again; 3 s at 100 Hz, σ_L 0.01 µH, and the
    acceleration prior of the calibrated default (q_e = 1/3 N/s²).  (A turnaround within 0.05 N of the peak
    is a coin toss on this curve, 0.1 µH/N²: measured, within ±1.4 nats either way.)"""
    pres = 0.45
    fpk = _peak(pres)
    t = np.arange(300) * 0.01
    tau = t - 1.5
    lams = _lams(pres, t.size)
    q = 1.0 / 3.0
    cross = fpk + 0.5 * tau + 0.07 * tau ** 2
    turn = fpk - 0.1 - 0.35 * tau ** 2
    c_turn, c_cross = shape_costs(t, _readings(cross, pres, seed), lams[0], 1, fpk, LO, HI, SIG, accel_std_n_per_s2=q)
    assert c_cross + 3.0 < c_turn
    c_turn, c_cross = shape_costs(t, _readings(turn, pres, seed), lams[0], 1, fpk, LO, HI, SIG, accel_std_n_per_s2=q)
    assert c_turn + 3.0 < c_cross


def test_the_prior_charges_the_fit_its_acceleration():
    """With the prior, each cost is the soft-L1 misfit plus ½ a² T / q_e² of the fitted trajectory: a turnaround
    needs an acceleration, so the prior raises its cost more than the crossing's."""
    pres = 0.0
    fpk = _peak(pres)
    t = np.arange(300) * 0.01
    lv = _readings(fpk + 0.4 * (t - 1.5), pres, seed=1)
    lams = _lams(pres, t.size)
    flat = shape_costs(t, lv, lams[0], 1, fpk, LO, HI, SIG)
    pri = shape_costs(t, lv, lams[0], 1, fpk, LO, HI, SIG, accel_std_n_per_s2=1.0 / 3.0)
    assert pri[0] - flat[0] > pri[1] - flat[1] >= -1e-9
    assert pri[0] - pri[1] > flat[0] - flat[1]


def test_bad_spans_are_refused():
    lams = _lams(0.0, 3)
    with pytest.raises(ValueError, match="at least 4 samples"):
        shape_costs(np.arange(3.0), np.ones(3), lams[0], 1, 2.0, LO, HI, SIG)
    with pytest.raises(ValueError, match="positive span"):
        shape_costs(np.zeros(5), np.ones(5), _lams(0.0, 5)[0], 1, 2.0, LO, HI, SIG)


@pytest.mark.parametrize("seed", range(3))
def test_the_hand_written_solver_equals_scipy_least_squares(seed):
    """actuator.passage_shape minimises with its own bounded Levenberg–Marquardt (scipy's TRF is ≈ 10× slower
    there); from the same starts, scipy.optimize.least_squares (soft-L1 loss, the same bounds) finds the same
    minima on a crossing and a turnaround (without the prior, where the two losses agree)."""
    pres = 0.3
    fpk = _peak(pres)
    t = np.arange(300) * 0.01
    tau = t - 1.5
    lams = _lams(pres, t.size)
    l1, l2, l3, l4, l5 = lams[0]
    s = (t - t[0]) / (t[-1] - t[0])
    b = np.stack([(1 - s) * (1 - 2 * s), 4 * s * (1 - s), s * (2 * s - 1)], axis=1)
    for force in (fpk + 0.5 * tau, fpk - 0.1 - 0.3 * tau ** 2):
        lv = _readings(force, pres, seed)
        got = shape_costs(t, lv, lams[0], 1, fpk, LO, HI, SIG)
        ref = []
        for end in ((LO, fpk), (fpk, HI)):
            lb, ub = np.array([LO, LO, end[0]]), np.array([fpk, HI, end[1]])

            def fun(x, lv=lv):
                f = np.maximum(b @ x, 1e-6)
                return (l1 * f ** l2 * np.exp(l3 * f ** l4) + l5 - lv) / SIG

            x0 = np.clip([0.5 * fpk, fpk, 0.5 * (end[0] + end[1])], lb + 1e-9, ub - 1e-9)
            ref.append(least_squares(fun, x0, bounds=(lb, ub), loss="soft_l1", f_scale=3.0, xtol=1e-12,
                                     ftol=1e-12, gtol=1e-12).cost)
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize("weight", [0.3, 1.0])
def test_the_misfit_weight_scales_the_readings_part_only(weight):
    """``misfit_weight`` w: the cost is w × the soft-L1 misfit + the acceleration prior.  Without the prior the
    minimum is w × the unweighted one (the same minimiser); with it, against the brute-force reference with its
    misfit × w.  ``explained`` scales its expectation by the same w."""
    from actuator import passage_shape as ps

    pres = 0.3
    fpk = _peak(pres)
    t = np.arange(300) * 0.01
    tau = t - 1.5
    lv = _readings(fpk + 0.5 * tau + 0.05 * tau ** 2, pres, seed=3)
    lams = _lams(pres, t.size)
    flat = shape_costs(t, lv, lams[0], 1, fpk, LO, HI, SIG)
    got = shape_costs(t, lv, lams[0], 1, fpk, LO, HI, SIG, misfit_weight=weight)
    np.testing.assert_allclose(got, weight * np.asarray(flat), rtol=1e-6)
    pri = shape_costs(t, lv, lams[0], 1, fpk, LO, HI, SIG, accel_std_n_per_s2=Q, misfit_weight=weight)
    # w·(misfit + ½a²T/(q√w)²) = w·misfit + ½a²T/q²: the reference with q·√w, times w
    ref = [weight * c for c in _reference(t, lv, lams, 1, fpk, Q * np.sqrt(weight))]
    for g, r in zip(pri, ref, strict=True):
        assert r - 0.05 <= g <= r + 1e-3
    m = 300 * ps._COST_MEAN
    assert ps.explained(weight * m, 300, weight) and not ps.explained(weight * 300 * 0.8, 300, weight)


def test_the_misfit_gate_uses_the_soft_l1_cost_moments():
    """``explained``'s mean and variance of one reading's cost under white noise (numpy Gauss–Hermite) equal
    scipy.integrate.quad's; a cost at the mean passes and one far above it does not."""
    from scipy import integrate

    from actuator import passage_shape as ps

    def cost(r):
        return 9.0 * (np.sqrt(1.0 + r * r / 9.0) - 1.0)

    def pdf(r):
        return np.exp(-0.5 * r * r) / np.sqrt(2.0 * np.pi)

    m1 = integrate.quad(lambda r: cost(r) * pdf(r), -np.inf, np.inf)[0]
    m2 = integrate.quad(lambda r: cost(r) ** 2 * pdf(r), -np.inf, np.inf)[0]
    assert ps._COST_MEAN == pytest.approx(m1, rel=1e-9) and ps._COST_VAR == pytest.approx(m2 - m1 * m1, rel=1e-9)
    assert ps.explained(300 * m1, 300) and not ps.explained(300 * 0.8, 300)


@pytest.mark.parametrize("pres", [0.0, 0.3, 0.65])
def test_inductance_and_slope_is_the_models_two_functions(pres):
    """The shape test's L and ∂L/∂F at one pressure's λ are :func:`inductance_uh` and :func:`dinductance_dforce`
    to the bit, finite at F = 0 and far outside Ω_F, and the slope is the derivative (central differences)."""
    f = np.concatenate([[0.0, 1e-12], np.linspace(1e-3, 60.0, 400)])
    lv, d1 = inductance_and_slope(tuple(float(v) for v in lambdas(P_DEMO, pres)), f)
    np.testing.assert_array_equal(lv, inductance_uh(P_DEMO, f, pres))
    np.testing.assert_array_equal(d1, dinductance_dforce(P_DEMO, f, pres))
    assert np.all(np.isfinite(lv)) and np.all(np.isfinite(d1))
    g, h = np.linspace(0.2, 4.5, 50), 1e-6
    fd = (inductance_uh(P_DEMO, g + h, pres) - inductance_uh(P_DEMO, g - h, pres)) / (2 * h)
    np.testing.assert_allclose(inductance_and_slope(tuple(lambdas(P_DEMO, pres)), g)[1], fd, rtol=1e-6, atol=1e-9)
