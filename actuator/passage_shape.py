"""Shape test for a passage check: which smooth force trajectory explains the raw readings around the peak?

The passage check (:mod:`actuator.passage`) scores its two hypotheses — the force *turned round* in the band
around the peak of L(F), or it *crossed* it — by the motion each needs, from the EKF's velocity states.  In
the band those states lag: the low-passed reading holds the estimate at the root below the peak while the
force goes on, the velocity collapses, and an accelerating crossing loses to a turnaround by a fraction of
a nat (measured on the simulated Fig. 7, docs/observer.md).

The readings themselves carry more.  Near the peak, L ≈ L_pk − ½κ(F − F_pk)².  A force crossing at speed v
gives a reading with a *parabolic* top, L_pk − ½κv²s²; a smooth turnaround below the peak,
F = F_pk − δ − cs², gives a *flat* one, L_pk − ½κ(δ + cs²)², that falls off as s⁴.  Only a kink —
F = F_pk − v|s|, a reversal in no time — makes a turnaround look like a crossing.  So this module fits,
for each hypothesis, the best force trajectory that is a quadratic in time over the span (from shortly
before the estimate entered the band to the end of the check) to the raw readings, with the force at the
span's start on the entry side and at its end on the hypothesis's side, under the calibrated model
L(F, P) and its residual σ_L, and returns both minimum costs in nats (½ Σ ρ(r²), r the normalised
residual, ρ the soft-L1 loss at 3 σ against EMI spikes), plus the acceleration the trajectory needs under
the check's own white-acceleration prior (½ a² T / q_e²: without it a turnaround below the peak, with a
reading offset at the peak, fits as well as the crossing that really happened).  The check adds the
difference to its velocity costs.

Pure maths (numpy; L and ∂L/∂F from :mod:`actuator.model`, with its overflow clipping), no I/O; called once
per passage check that runs its window out, not per sample (a median 6 ms, at most 18 ms, for both hypotheses
from three starts each: 56 checks of a synthetic Fig. 7 on this 2-vCPU VM; the model's clipped exponentials,
used since the sixteenth session's review instead of an unclipped copy, cost ≈ 0.6 ms of it, measured 2.7–2.9
against 3.3–3.5 ms on one 2.5 s span).
"""

from __future__ import annotations

import math

import numpy as np

from actuator.model import inductance_and_slope

__all__ = ["shape_costs", "explained"]

#: the soft-L1 loss's scale (σ): a residual beyond ~3 σ_L counts linearly, so one EMI spike that slipped the
#: gate cannot decide a passage
_F_SCALE = 3.0
#: smallest force the trajectory may take (N): F^λ2 at F = 0 has an infinite derivative for λ2 < 1
_F_MIN = 1e-6


def _soft_l1_moments() -> tuple[float, float]:
    """Mean and variance of one reading's cost ½ρ(r²) when the model is right (r ~ N(0, 1)): Gauss–Hermite
    quadrature, 100 nodes (equal to scipy.integrate.quad's to 1e-15, measured; numpy only, so that the first
    passage check in a live process imports nothing)."""
    from numpy.polynomial.hermite_e import hermegauss

    c2 = _F_SCALE * _F_SCALE
    r, w = hermegauss(100)
    w = w / np.sqrt(2.0 * np.pi)
    cost = c2 * (np.sqrt(1.0 + r * r / c2) - 1.0)
    m1 = float(w @ cost)
    return m1, float(w @ (cost * cost)) - m1 * m1


#: per reading (0.466, 0.387 at 3 σ)
_COST_MEAN, _COST_VAR = _soft_l1_moments()
#: a fit whose cost exceeds its expectation by more than this many standard deviations does not explain the
#: readings (an offset at the peak: the drift, or the model's error there)
_MISFIT_SIGMAS = 3.0


def explained(cost_nats: float, n: int, weight: float = 1.0) -> bool:
    """Whether the better fit's cost over ``n`` readings is what white noise of σ_L gives (within
    ``_MISFIT_SIGMAS`` standard deviations; ``weight``: the misfit's weight in the cost, :func:`shape_costs`).
    Where it is not, the model does not reproduce these readings and their shape says nothing reliable about the
    side: measured on the shipped simulator, the fits that decided a passage the wrong way by 4–9 nats cost
    0.57–0.86 nats per reading against 0.3–0.4 elsewhere."""
    return cost_nats <= weight * (n * _COST_MEAN + _MISFIT_SIGMAS * np.sqrt(n * _COST_VAR))


def _bounded_lm(resjac, x: np.ndarray, lb: np.ndarray, ub: np.ndarray, iters: int = 60) -> float:
    """min ½‖r(x)‖² over the box lb ≤ x ≤ ub by Levenberg–Marquardt with an active set (a coordinate at a bound
    whose gradient points out of the box is held there for the step) → the minimum cost.

    Hand-written because ``scipy.optimize.least_squares`` (TRF) costs ≈ 4 ms per solve here, against ≈ 1 ms
    (measured: 23 against 6 ms a check): the check runs six solves at the end of a window inside the live
    process's sample loop.  Tested equal to
    it, and to a brute-force search (tests/test_passage_shape.py)."""
    r, j = resjac(x)
    c = 0.5 * float(r @ r)
    mu = 1e-3
    for _ in range(iters):
        g = j.T @ r
        h = j.T @ j
        free = ~(((x <= lb) & (g > 0.0)) | ((x >= ub) & (g < 0.0)))
        if not free.any():
            break
        step = np.zeros_like(x)
        hf = h if free.all() else h[np.ix_(free, free)]
        try:
            step[free] = np.linalg.solve(hf + mu * np.diag(np.diag(hf) + 1e-12), -g[free])
        except np.linalg.LinAlgError:
            mu *= 10.0
            continue
        xn = np.clip(x + step, lb, ub)
        rn, jn = resjac(xn)
        cn = 0.5 * float(rn @ rn)
        if cn < c:
            done = c - cn < 1e-8 * (1.0 + c)  # ~1e-5 nats on a span's ~300
            x, r, j, c = xn, rn, jn, cn
            mu = max(mu * 0.3, 1e-9)
            if done:
                break
        else:
            mu *= 10.0
            if mu > 1e8:
                break
    return c


def _basis(s: np.ndarray) -> np.ndarray:
    """(n, 3) Lagrange basis of the quadratic through (0, f0), (½, fm), (1, f1) at normalised times s."""
    return np.stack([(1.0 - s) * (1.0 - 2.0 * s), 4.0 * s * (1.0 - s), s * (2.0 * s - 1.0)], axis=1)


def shape_costs(t_s: np.ndarray, l_uh: np.ndarray, lam, entry_side: int, f_peak_n: float,
                lo_n: float, hi_n: float, sigma_uh: float, starts: tuple[tuple[float, float, float], ...] = (),
                accel_std_n_per_s2: float | None = None, misfit_weight: float = 1.0) -> tuple[float, float]:
    """Minimum costs (nats) of the turnaround and the crossing hypotheses over one span of readings.

    t_s, l_uh: (n,) times (s, increasing) and raw readings (µH) of the span.  lam: λ1..λ5 at the span's
    pressure (steady: the caller checks).  entry_side: the side of F_peak the force was on at the span's start
    (+1 below it, the rising side; −1 above).  f_peak_n: the peak of L(F) (N).  lo_n, hi_n: Ω_F (N).
    sigma_uh: σ_L (µH).  starts: extra initial guesses (f0, f_mid, f_end) in N, each clipped into a
    hypothesis's bounds.
    accel_std_n_per_s2: q_e, the std of the force's white acceleration: the trajectory's constant acceleration
    a costs ½ a² T / q_e² more (None: no prior).
    misfit_weight: the readings' misfit enters the cost × this (the observer's ≤ 1 at rates above 100 Hz: the
    readings then carry less independent evidence each, as the model's error is slow; docs/observer.md).
    Returns (cost_turn, cost_cross): the force ends on the entry side, or on the other one.
    """
    t = np.asarray(t_s, dtype=float)
    y = np.asarray(l_uh, dtype=float)
    span = t[-1] - t[0]
    if t.size < 4 or not span > 0.0:
        raise ValueError(f"shape_costs needs at least 4 samples over a positive span, got {t.size} over {span} s")
    b = _basis((t - t[0]) / span)
    lam5 = tuple(float(v) for v in lam)
    inv = 1.0 / sigma_uh
    sw = math.sqrt(misfit_weight)

    # the acceleration prior as one more residual: F'' = (4 f0 − 8 fm + 4 f1)/T² is constant over the span, and
    # white acceleration of std q_e costs ½ F''² T / q_e² over it
    q = accel_std_n_per_s2
    pri = None if q is None else np.array([4.0, -8.0, 4.0]) * (np.sqrt(span) / (q * span ** 2))

    c2 = _F_SCALE * _F_SCALE

    def robust(r):
        """The soft-L1 loss folded into the residuals, ½ Σ r̃² = ½ Σ ρ(r²), so that the prior below stays
        quadratic (least_squares' own ``loss`` would apply to every residual): r̃ = sign(r)·sqrt(ρ(r²)) with
        ρ(z) = 2C²(sqrt(1 + z/C²) − 1), and dr̃/dr = ρ'(r²)·r/r̃ (→ 1 at r = 0)."""
        root = np.sqrt(1.0 + r * r / c2)
        rt = np.sign(r) * np.sqrt(2.0 * c2 * (root - 1.0))
        small = np.abs(r) < 1e-8
        d = np.where(small, 1.0, r / (root * np.where(small, 1.0, rt)))
        return rt, d

    def resjac(x):
        lv, d1 = inductance_and_slope(lam5, np.maximum(b @ x, _F_MIN))
        rt, d = robust((lv - y) * inv)
        rt = rt * sw
        j = (sw * d * d1 * inv)[:, None] * b
        if pri is None:
            return rt, j
        return np.append(rt, pri @ x), np.vstack([j, pri])

    ent = (lo_n, f_peak_n) if entry_side == 1 else (f_peak_n, hi_n)
    other = (f_peak_n, hi_n) if entry_side == 1 else (lo_n, f_peak_n)
    costs = []
    for end in (ent, other):
        lb = np.array([ent[0], lo_n, end[0]])
        ub = np.array([ent[1], hi_n, end[1]])
        guesses = [(0.5 * (ent[0] + ent[1]), f_peak_n, 0.5 * (end[0] + end[1]))]
        guesses += [tuple(g) for g in starts]
        costs.append(min(_bounded_lm(resjac, np.clip(np.asarray(g, dtype=float), lb, ub), lb, ub) for g in guesses))
    return costs[0], costs[1]
