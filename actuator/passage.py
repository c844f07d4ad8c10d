"""Passage check: after the force estimate crosses the band around the peak of L(F), which side is it on?

Near the peak of the L–F curve the inductance cannot tell the force apart (∂L/∂F → 0), and the two
sides of the peak are mirror images: a force that *crossed* the peak and one that *turned round* in the
band produce the same inductance afterwards.  The paper keeps the branch by the prediction (J_dyn,
J_reg): the estimate leaves the band on whichever side the constant-velocity prior carried it to.  In
the weakly informative band the EKF's velocity lags the truth, and it often leaves on the wrong side
(measured: docs/observer.md).

What this module adds, beyond the paper: when the estimate *leaves* the band, a second hypothesis is
forked — the mirror state on the other side (the root of the low-passed L there, velocity and
covariance mapped through the slope ratio ρ = L′(F)/L′(F_m) so that both predict the same dL/dt) —
and both run, each restricted to its side, for ``passage_window_s``.  Both explain the inductance
equally well by construction; what tells them apart is the motion each one needs, scored under the
white-acceleration prior with the force's *typical* acceleration q_e (= ``passage_accel_fraction`` ×
q, q being 3 × the RMS acceleration after calibration):

* the kink: from the velocity v_in the estimate had when it entered the band to the velocity each
  hypothesis has at the fork, over the time T_band spent in the band:
  ½ (v_fork − v_in)² / (q_e² T_band + var v_in) — a crossing keeps its velocity, a turnaround must
  reverse it;
* the drift after the fork: ½ (v(t) − v_fork)² / (q_e² (t − t_fork)) — on the mirror side the slope
  differs, so the mirror must speed up or slow down to follow the same L(t);
* infeasibility: a hypothesis pinned at a bound of its side (Ω_F's end, or back at the peak) while the
  other is not.

The check ends when the window is over, when the primary comes back into the band, or when one
hypothesis is pinned; the cheaper one is kept (it becomes the observer's state), the other dropped.
During the window the reported estimate is the hypothesis that is cheaper *so far* (kink + drift up to
this sample; at the fork, the one with the smaller kink), with a hysteresis of ``_REPORT_HYST`` nats against
flicker in its changes — the running MAP choice — raised to
``_REPORT_HYST_LATE`` in the window's second half, where the end's decision (with the shape test, below) is
near and late changes of the report were mostly undone by it (measured); the decision at the end of the window
is unchanged.  Cost: a copy of the observer's state per passage and
two steps per sample during the window.

The peak touch (``ObserverConfig.passage_touch_s``): the check starts only when the estimate passes through the
band.  After a late crossing the estimate can still be moving up the falling side, beyond the band, when the
force turns and comes back through the peak — beyond the band the reading's return to the peak's height is
only ~2 σ_f above what the estimate explains, which the EKF barely follows — and then the falling reading looks
like a force rising further on the falling side (measured on an actuator whose peak lies late in the stroke:
docs/observer.md).  So when the low-passed reading stays at the model's peak height (within
``passage_touch_sigmas`` σ_f, default 1) for ``passage_touch_s`` while the estimate lies on the falling side more than
:func:`touch_far` band half-widths beyond the peak and moves up it, the estimate is put at the band's edge with
its velocity reflected, as if it had entered the band then, and a running check ends there.  Nearer the band
a reading at the peak's height is within noise of the estimate's own; on the steep rising side the EKF follows
the reading by itself, and there the residual L–F hysteresis can hold the reading near the peak's height while
the force is already 0.4 N below it (measured: a touch there sent a correct estimate over the peak); the rule
leaves both alone.

The shape test (``ObserverConfig.passage_shape``, :mod:`actuator.passage_shape`): the velocity costs read the
EKF's velocity states, and those lag in the band — the low-passed reading holds the estimate at the root below
the peak while the force goes on, and an accelerating crossing then loses to a turnaround by a fraction of a
nat.  So when the window has run its course, one force trajectory quadratic in time is fitted to the *raw*
readings from ``_SHAPE_PRE_S`` before the estimate was last outside the band to the check's end, once ending on
each hypothesis's side, under the same white-acceleration prior; the two fits' costs are added to the
hypotheses'.  The observer keeps the accepted raw readings of the last few seconds for it (one deque append
per sample, ≈ 0.2 µs); the fits cost a median 6 ms (at most 18 ms measured) once per check whose window ran out.

Functions here operate on a :class:`actuator.observer.HybridObserver` (its private state); the observer
calls them from ``step``.  Pure maths, no I/O.
"""

from __future__ import annotations

import collections
import copy
import math
from typing import NamedTuple

import numpy as np

from actuator.passage_shape import explained, shape_costs

__all__ = ["Passage", "CLOSE_MARGIN_NATS", "reset_passage", "passage_touch", "passage_watch", "passage_window",
           "touch_far"]

#: a passage decided by less than this many nats (odds e:1) is a close call.  Measured on the simulated
#: Fig. 7 (5 error budgets × 4 seeds, 545 passages judged against the true side): decisions with a margin
#: below 1 nat were wrong 38 times in 170, those above 18 times in 375 (docs/observer.md, Diagnostics).
CLOSE_MARGIN_NATS = 1.0
#: the observer keeps the last this many passages (a live process runs for days)
_LOG_LEN = 1000
#: what the primary keeps when it takes the mirror's state: the check's switch and its bookkeeping
#: (the touch accumulator depends on the reading only, and only the primary's is updated during a check)
_OWN = ("_pc_on", "_splits", "_switches", "_close", "_ended", "_passages", "_side_close", "_touches", "_touch_acc",
        "_pc_buf", "_shapes")


class Passage(NamedTuple):
    """One passage check, at its end.

    t_fork_s: when the mirror hypothesis was forked (s).  t_s: when the check ended (s).
    pressure_mpa: the filtered pressure then.  force_n: the kept estimate then (N).  branch: its side of
    the peak (+1 rising, −1 falling).  switched: the mirror was kept.  margin_nats: the losing hypothesis's
    cost minus the winner's (nats; ``inf`` when the loser was pinned at a bound of its side) — how clear the
    decision was; below :data:`CLOSE_MARGIN_NATS` it is a close call.  shape_nats: the shape test's part of
    it, the mirror's shape cost minus the primary's (nats; > 0 favours the primary; NaN where the test did not
    apply: :mod:`actuator.passage_shape`).
    """

    t_fork_s: float
    t_s: float
    pressure_mpa: float
    force_n: float
    branch: int
    switched: bool
    margin_nats: float
    shape_nats: float = math.nan

#: during the window the reported hypothesis changes when the other one's running cost is lower by more
#: than this (nats): a small hysteresis against flicker.  (Until 2026-12-14 the report followed the kink
#: cost alone with a margin of ln 20, i.e. it ignored the evidence gathered during the window: measured
#: 2.2 → 1.1 % on the synthetic Fig. 7 at 0.01 µH, 12.8 → 3.9 % on a linear-stage trace, docs/observer.md.)
_REPORT_HYST = 0.25
#: … and in the window's second half by more than this (nats: a close call's margin).  Late in the window the
#: decision at its end, which adds the shape test, is at most half a window away, and a late change of the
#: report was mostly wrong: traced, an accelerating crossing whose EKF velocity had collapsed in the band
#: (v ≈ 0 at the fork) — the crossing hypothesis must then speed up, its drift cost grows, and 0.8 s into the
#: window the report went back to the turnaround until the end's shape test undid it 0.2 s later (a 2.2 N
#: error).  Measured on the simulated Fig. 7 (docs/observer.md, *The running report's late hysteresis*): at the
#: paper-consistent budgets, 16 seeds each, 0.25 → 1 nat took the runs without a decision episode from 15 to 16
#: (0.010 µH) and from 13 to 16 (0.008 µH, drift 0.001 µH); 0.5 and 2 nats gave the same.
_REPORT_HYST_LATE = CLOSE_MARGIN_NATS
#: the fraction of ``passage_window_s`` after which the late hysteresis applies
_REPORT_LATE_FRACTION = 0.5
#: shortest band dwell time used in the kink cost (s): a shorter dwell is a jump, not physics
_MIN_DWELL_S = 0.05
#: the shape test's span starts this long before the estimate entered the band (s): the reading's approach to
#: the peak is part of its shape
_SHAPE_PRE_S = 0.5
#: … and is used only when the span is at most this long (s): over a longer dwell (a force resting at the band's
#: edge) one quadratic is no model of the force
_SHAPE_MAX_S = 4.0
#: … and has at least this many readings
_SHAPE_MIN_N = 20
#: raw readings kept for the shape test (8 s at 1 kHz)
_SHAPE_BUF = 8192


def reset_passage(obs) -> None:
    """Passage-check state of a fresh observer."""
    obs._pc_shadow = None
    obs._pc_in = False
    obs._pc_d = math.inf  # last distance |F − F_peak| (N)
    obs._pc_vin = 0.0
    obs._pc_pin = 0.0  # velocity variance at band entry
    obs._pc_tin = 0.0
    obs._pc_tfork = 0.0
    obs._pc_k = 0.0  # kink cost of this hypothesis (nats)
    obs._pc_v0 = 0.0  # its velocity at the fork
    obs._pc_rep = 0
    obs._splits = obs._switches = obs._close = obs._ended = 0
    obs._nh = 1
    obs._passages = collections.deque(maxlen=_LOG_LEN)
    obs._side_close = False  # the last check was a close call (cleared by a re-acquisition)
    obs._touch_acc = 0.0  # time the reading has spent at the peak's height with the estimate outside the band (s)
    obs._touches = 0
    obs._shapes = 0  # checks decided with the shape test
    obs._pc_buf = collections.deque(maxlen=_SHAPE_BUF)  # (t, raw L, raw P, F) of accepted samples


def _band(obs) -> tuple[float, float]:
    pf = obs._pf
    if pf == pf and (abs(pf - obs._cp) > obs._p_tol or obs._cp != obs._cp):
        obs._peak_at(pf)
    return obs._fpk, obs._band


#: a touch acts only on an estimate more than this many band half-widths beyond the peak (nearer, a reading at
#: the peak's height is within noise of what the estimate itself explains: measured, a force lingering at the
#: band's edge on the simulated Fig. 7 tripped a touch that then sent the estimate over the peak)
_TOUCH_FAR = 1.25


def touch_far(sigmas: float, band_factor: float) -> float:
    """How far beyond the peak (band half-widths) an estimate must lie for a touch: ``_TOUCH_FAR``, or farther
    where the reading the estimate explains would otherwise lie less than one σ_f below the touch's line at
    ``sigmas`` σ_f.  Near the peak L falls by (d/w)²·b²·σ_f at d from it (w the band half-width, b
    ``passage_band_factor``), so that needs d/w ≥ sqrt(1 + sigmas)/b.  (Measured: with the line at one σ_f
    and 1.25 half-widths, a steady crossing by 0.6 N tripped a touch with the estimate 0.03 N ahead of the
    force, 19 % force NRMSE instead of 1.3 %.)"""
    return max(_TOUCH_FAR, math.sqrt(1.0 + sigmas) / band_factor)


def _far_away(obs) -> bool:
    """The estimate is on the falling side, beyond ``obs._touch_far`` band half-widths from the peak
    (:func:`touch_far`), and moving away from it (up the falling side)."""
    fpk, w = _band(obs)
    return obs._F > fpk + obs._touch_far * w and obs._v > 0.0


def _touch_due(obs, est) -> bool:
    """Accumulate the time the low-passed reading spends at the model's peak height (within
    ``passage_touch_sigmas`` σ_f of it), decaying as fast when it is not; True once it reaches
    ``passage_touch_s`` while the estimate is far up the falling side and still moving up (then the reading
    contradicts both where the estimate is and where it is going)."""
    acc = obs._touch_acc
    if est.rejected or est.gap:
        acc = 0.0
    elif est.filtered_inductance_uh >= obs._touch_l:
        acc += obs._last_dt
    else:
        acc -= obs._last_dt
        acc = acc if acc > 0.0 else 0.0
    if acc >= obs._touch_s:
        obs._touch_acc = 0.0
        return _far_away(obs)
    obs._touch_acc = acc
    return False


def _into_band(obs, t: float) -> None:
    """The reading says the force is at the peak: put the estimate at the band's edge on the falling side with
    its velocity reflected (the force moved towards the peak, so a velocity pointing away from it — kept from
    before, when the inductance barely constrained it — is contradicted), as if it had entered the band now;
    its next exit forks the mirror as usual.  (Put at the peak itself instead, the estimate crosses sooner:
    measured, better on the late-peak rig and worse on the synthetic Fig. 7 at 0.02 µH; docs/observer.md.)"""
    fpk, w = _band(obs)
    obs._F = fpk + 0.999 * w
    obs._p00 = max(obs._p00, w * w)
    obs._v = -obs._v
    obs._p01 = -obs._p01
    obs._pc_in = True
    obs._pc_d = 0.999 * w
    obs._pc_vin = obs._v
    obs._pc_pin = obs._p11
    obs._pc_tin = t
    obs._touches += 1


def passage_touch(obs, est) -> None:
    """Outside the band and outside a check: a reading that stays at the peak's height means the force is in the
    band whatever the estimate says (it sat up the falling side while the force came back through the peak)."""
    if _touch_due(obs, est):
        _into_band(obs, est.t_s)


def passage_watch(obs, est):
    """After a normal step: detect band entry (remember the velocity) and exit (fork the mirror)."""
    if est.rejected or est.gap or obs._fl is None:  # the band needs the filter's noise gain
        obs._pc_in = False
        obs._pc_d = math.inf
        return est
    fpk, w = _band(obs)
    d = abs(obs._F - fpk)
    last, obs._pc_d = obs._pc_d, d
    if w <= 0.0:
        obs._pc_in = False
        return est
    inside = d < w
    forked = False
    if inside and not obs._pc_in:
        obs._pc_vin = obs._v
        obs._pc_pin = obs._p11
        obs._pc_tin = est.t_s
    elif obs._pc_in and not inside and last < w:  # left by moving, not by the band narrowing
        _fork(obs, est.t_s, fpk)
        forked = obs._pc_shadow is not None
    obs._pc_in = inside
    # a check that starts with this sample: its flag says so (no one-sample gap between the band and the window
    # in BRANCH_UNCERTAIN); the estimate itself was formed before the fork (hypotheses still 1)
    return est._replace(side_uncertain=True) if forked else est


def _fork(obs, t: float, fpk: float) -> None:
    from actuator.observer import _global_argmin, _ind3

    lam = obs._lams_of(obs._pf)
    side = 1 if obs._F < fpk else -1  # the primary leaves on this side; the mirror takes the other
    lo_b, hi_b = (fpk, obs._hi) if side == 1 else (obs._lo, fpk)
    if not hi_b > lo_b:
        return
    fm, _, _ = _global_argmin(lo_b, hi_b, 2.0 * fpk - obs._F, obs._lhold, lam, obs.lambda_fit, 0.0, 0.0, 0.0,
                              obs._h_max, obs._tol)
    d1a = _ind3(obs._F, *lam)[1]
    d1b = _ind3(fm, *lam)[1]
    rho = d1a / d1b if abs(d1b) > 1e-12 else -1.0
    rho = -5.0 if rho < -5.0 else (-0.2 if rho > -0.2 else rho)
    b = _clone(obs)
    b._pc_on = False
    b._F, b._v = fm, rho * obs._v
    r2 = rho * rho
    b._p00, b._p01, b._p11 = r2 * obs._p00, r2 * obs._p01, r2 * obs._p11
    b._slo, b._shi = lo_b, hi_b
    obs._slo, obs._shi = (obs._lo, fpk) if side == 1 else (fpk, obs._hi)
    dwell = t - obs._pc_tin
    dwell = dwell if dwell > _MIN_DWELL_S else _MIN_DWELL_S
    # the velocity change's prior variance over the dwell, plus the entry velocity's own uncertainty
    den = 2.0 * (obs._pc_qe2 * dwell + obs._pc_pin)
    obs._pc_k = (obs._v - obs._pc_vin) ** 2 / den
    b._pc_k = (b._v - obs._pc_vin) ** 2 / den
    obs._pc_v0, b._pc_v0 = obs._v, b._v
    obs._pc_tfork = t
    # the hypothesis reported during the window (0 primary, 1 mirror): from the fork on, the cheaper one.  The
    # hysteresis is against flicker in the report's *changes*; the first report is the MAP at the fork, not the
    # primary by default.  (Until 2026-12-15 it was the primary, which the mirror then had to beat by 0.25 nats:
    # on the synthetic traces the report showed a stalled primary's wrong side for the first part of the window,
    # 17 -> 14 flips and 9.85 -> 9.29 % mean NRMSE over 20 traces; docs/observer.md.)
    obs._pc_rep = 1 if b._pc_k < obs._pc_k else 0
    obs._pc_shadow = b
    obs._splits += 1
    obs._nh = b._nh = 2


def _clone(obs):
    """A copy of the observer that shares what never changes (parameters, configuration, filter
    coefficients) and owns its mutable state: EKF, clock, filter states, length-estimator state
    (≈ 10× cheaper than ``copy.deepcopy``; a force resting at the band's edge forks often)."""
    b = copy.copy(obs)
    b._clock = copy.copy(obs._clock)
    b._clock._dts = list(obs._clock._dts)
    for name in ("_fl", "_fp"):
        f = getattr(obs, name)
        if f is not None:
            g = copy.copy(f)
            g._z = [list(z) for z in f._z]
            setattr(b, name, g)
    if b._fl is not None:
        two = b._fl.n_sections == 2
        b._fl_step = b._fl.step2 if two else b._fl.step
        b._fp_step = None if b._fp is None else (b._fp.step2 if two else b._fp.step)
    if obs.length_estimator is not None:
        b.length_estimator = copy.deepcopy(obs.length_estimator)
    return b


def _shape(obs, b, t: float, fpk: float) -> tuple[float, float]:
    """The shape test's costs (nats) of the primary and the mirror, or (0, 0) where it does not apply: a span
    longer than ``_SHAPE_MAX_S``, too few readings, readings that do not reach back to the band entry, a
    pressure that moved within the span (the force then jumps with it: no quadratic), or fits that do not
    explain the readings (:func:`actuator.passage_shape.explained`)."""
    # Where the estimate was last outside the band before the fork, and on which side.  Not the check's own
    # band entry: a rejected sample inside the band (a spike) makes the next one count as a new entry, on
    # whichever side the estimate then is (measured: a synthetic crossing whose estimate ran ahead of the force
    # "entered" from the falling side, and the shape test, told the force started there, chose the wrong side).
    # One walk back through the buffer (time-ordered) collects the span too: everything after t_out, then back
    # to t_out − _SHAPE_PRE_S.
    tf, w = obs._pc_tfork, obs._band
    entry = 0
    t_out = t0 = -math.inf
    inside = False  # walking back from the fork: first the sample(s) that left the band, then its dwell in it
    rows = []
    for r in reversed(obs._pc_buf):
        if r[0] < t0:
            break
        rows.append(r)
        if entry or r[0] > tf:
            continue
        if abs(r[3] - fpk) < w:
            inside = True
        elif inside:
            entry, t_out = (1 if r[3] < fpk else -1), r[0]
            t0 = t_out - _SHAPE_PRE_S
            if t - t0 > _SHAPE_MAX_S:
                return 0.0, 0.0
    if entry == 0 or len(rows) < _SHAPE_MIN_N or obs._pc_buf[0][0] > t_out:
        return 0.0, 0.0
    rows.reverse()
    ts, ls, ps, fs = (np.array(c) for c in zip(*rows, strict=True))
    if np.ptp(ps) > 4.0 * obs._p_dead:
        return 0.0, 0.0
    lam = obs._lams_of(float(np.median(ps)))  # one λ: P is steady
    mid = fs[fs.size // 2]
    starts = ((fs[0], mid, obs._F), (fs[0], mid, b._F))
    try:
        turn, cross = shape_costs(ts, ls, lam, entry, fpk, obs._lo, obs._hi, math.sqrt(obs._sig2), starts,
                                  accel_std_n_per_s2=math.sqrt(obs._pc_qe2), misfit_weight=obs._shape_w)
    except (ValueError, FloatingPointError):
        return 0.0, 0.0
    if not explained(min(turn, cross), ts.size, obs._shape_w):
        return 0.0, 0.0
    primary_turned = (1 if obs._F < fpk else -1) == entry
    return (turn, cross) if primary_turned else (cross, turn)


def _pinned(o) -> bool:
    f = o._F
    return f <= o._slo + 1e-9 or f >= o._shi - 1e-9


def passage_window(obs, ea, eb):
    """During a check: both hypotheses stepped (``ea`` primary, ``eb`` mirror); resolve when due."""
    b = obs._pc_shadow
    t = ea.t_s
    fpk, w = _band(obs)
    dt = t - obs._pc_tfork
    qe2 = obs._pc_qe2
    ca, cb = obs._pc_k, b._pc_k
    if dt > 0.0:
        ca += (obs._v - obs._pc_v0) ** 2 / (2.0 * qe2 * dt)
        cb += (b._v - b._pc_v0) ** 2 / (2.0 * qe2 * dt)
    pa, pb = _pinned(obs), _pinned(b)
    back = abs(obs._F - fpk) < w
    touch = not back and _touch_due(obs, ea)
    if not (dt >= obs.config.passage_window_s or back or touch or pa or pb or ea.gap):
        rep = obs._pc_rep
        hyst = _REPORT_HYST if dt < _REPORT_LATE_FRACTION * obs.config.passage_window_s else _REPORT_HYST_LATE
        if rep == 0 and ca - cb > hyst:
            rep = 1
        elif rep == 1 and cb - ca > hyst:
            rep = 0
        obs._pc_rep = rep
        return eb if rep else ea
    # A hypothesis pinned at a bound of its side while the other is free cannot explain the inductance on
    # its side: it loses whatever the velocity costs say.  (Until 2026-12-14 it was charged 50 nats.  But
    # pinning drops the velocity that points out of the side, which zeroes its drift cost: in the simulated
    # Fig. 11 a fast pressure transient had driven both velocities to ±3–4 N/s (costs 208 and 337 nats);
    # the mirror then hit the top of Ω_F, its cost fell to ≈ 50, it won, and the estimate stayed at 4.85 N
    # for the remaining 95 s while the true force was 1 N.  Measured; tests/test_observer_sim.py.)
    # the shape test only where the window ran its course: a check that ends because the primary came back into
    # the band (or the reading touched the peak) ends with the force near the peak, where both hypotheses' fits
    # end alike and their difference is noise (measured: a slow synthetic crossing, 0.2 N/s, switched by 0.06 nats)
    shape = math.nan
    if pa == pb and obs._shape_on and dt >= obs.config.passage_window_s and not (back or touch or ea.gap):
        ga, gb = _shape(obs, b, t, fpk)
        if ga != gb:
            ca += ga
            cb += gb
            shape = gb - ga
            obs._shapes += 1
    switch = pa if pa != pb else cb < ca
    margin = math.inf if pa != pb else abs(cb - ca)
    t_fork = obs._pc_tfork
    if switch:
        keep = {k: obs.__dict__[k] for k in _OWN}
        obs.__dict__.update(b.__dict__)
        obs.__dict__.update(keep)
        obs._switches += 1
    obs._pc_shadow = None
    obs._slo, obs._shi = obs._lo, obs._hi
    obs._nh = 1
    obs._pc_in = abs(obs._F - fpk) < w
    if obs._pc_in:
        obs._pc_vin, obs._pc_tin = obs._v, t
    elif touch and _far_away(obs):  # the hypothesis kept is also contradicted by the reading
        _into_band(obs, t)
    obs._ended += 1
    obs._side_close = margin < CLOSE_MARGIN_NATS
    if obs._side_close:
        obs._close += 1
    obs._passages.append(Passage(t_fork, t, obs._pf, obs._F, 1 if obs._F < fpk else -1, bool(switch), margin, shape))
    return eb if switch else ea
