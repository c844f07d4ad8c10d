"""The FR-PTCA self-sensing model (paper Sec. III) — pure maths, no I/O.

Inductance model (paper Eq. 2–3)::

    L(F, P) = λ1(P) · F^λ2(P) · exp(λ3(P) · F^λ4(P)) + λ5(P),     λi(P) = p[2i-2]·P + p[2i-1]

with F in newtons, P in MPa and L in µH; ``p`` holds the 10 parameters in the paper's order
(p1 … p10 → ``p[0]`` … ``p[9]``).  The curve is non-monotonic in F (a peak where ∂L/∂F = 0), which
is why force cannot be read off by a static inverse (see :mod:`actuator.observer`).

Dynamic (control-oriented) model (paper Eq. 1)::

    F = k · (x − x0) + c · P

with k in N/m, x and x0 in mm, c in N/MPa (paper, 100 mm sample: k = 38.6 N/m, c = 1.631 N/MPa).

Both are safe everywhere: F is floored at 0 (and at :data:`FORCE_FLOOR_N` where a power of F with
a negative exponent would appear), the exponent is clipped so ``exp`` cannot overflow, so no input
gives NaN or inf unless the input itself is NaN.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FORCE_FLOOR_N",
    "N_PARAMS",
    "InductanceModel",
    "DynamicModel",
    "SwingGain",
    "lambdas",
    "peak_force_n",
    "peak_forces_n",
    "inductance_uh",
    "dinductance_dforce",
    "inductance_and_slope",
]

N_PARAMS = 10
#: Smallest force used inside powers of F, so F^(λ−1) stays finite at F = 0.
FORCE_FLOOR_N = 1e-9
#: exp() argument clip: exp(700) ≈ 1e304 is still finite in float64.
_EXP_CLIP = 700.0


def lambdas(p: np.ndarray, pressure_mpa: float | np.ndarray) -> np.ndarray:
    """λ1..λ5 at pressure P: array of shape (5,) + shape(P)."""
    p = np.asarray(p, dtype=float)
    pres = np.asarray(pressure_mpa, dtype=float)
    return np.stack([p[2 * i] * pres + p[2 * i + 1] for i in range(5)])


def peak_force_n(l2: float, l3: float, l4: float) -> float:
    """Force of the stationary point (−λ2/(λ3 λ4))^(1/λ4) of F^λ2·exp(λ3 F^λ4) (the peak of L(F)); inf if there
    is none.  Scalar (the observer's per-pressure cache); :func:`peak_forces_n` over pressures."""
    if l4 == 0.0 or l3 == 0.0:
        return math.inf
    ratio = -l2 / (l3 * l4)
    if ratio <= 0.0:
        return math.inf
    try:
        return ratio ** (1.0 / l4)
    except OverflowError:
        return math.inf


def peak_forces_n(p: np.ndarray, pressure_mpa) -> np.ndarray:
    """F_peak(P) (N), the force of the peak of L(F) at each pressure (shape of ``pressure_mpa``): inf where there
    is none, NaN at a non-finite pressure.  :func:`peak_force_n` once per distinct pressure (on Python floats:
    numpy's vector pow differs from it by an ulp)."""
    pres = np.asarray(pressure_mpa, dtype=float)
    vals, inv = np.unique(pres, return_inverse=True)
    fin = math.isfinite
    out = [peak_force_n(l2, l3, l4) if fin(l2) and fin(l3) and fin(l4) else math.nan  # no pressure, no peak force
           for l2, l3, l4 in lambdas(p, vals)[1:4].T.tolist()]
    return np.asarray(out, dtype=float)[inv].reshape(pres.shape)


def _power_terms(l2, l3, l4, force_n):
    """(F floored, F^λ4, F^λ2 · exp(λ3 F^λ4)) — the exponentials L and ∂L/∂F share, each clipped finite."""
    f = np.maximum(np.asarray(force_n, dtype=float), FORCE_FLOOR_N)
    logf = np.log(f)
    # F^λ2 · exp(λ3 F^λ4) = exp(λ2 ln F + λ3 exp(λ4 ln F)); one clipped exp keeps it finite.
    f_l4 = np.exp(np.clip(l4 * logf, -_EXP_CLIP, _EXP_CLIP))
    return f, f_l4, np.exp(np.clip(l2 * logf + l3 * f_l4, -_EXP_CLIP, _EXP_CLIP))


def _slope(l1, l2, l3, l4, f, f_l4, e):
    # The product can still overflow to inf near F=0 for exotic exponents: clip to a huge finite.
    return np.clip(l1 * e * (l2 + l3 * l4 * f_l4) / f, -1e300, 1e300)


def inductance_uh(p: np.ndarray, force_n, pressure_mpa) -> np.ndarray:
    """L(F, P) in µH, vectorised over broadcastable ``force_n`` and ``pressure_mpa``."""
    l1, l2, l3, l4, l5 = lambdas(p, pressure_mpa)
    return l1 * _power_terms(l2, l3, l4, force_n)[2] + l5


def dinductance_dforce(p: np.ndarray, force_n, pressure_mpa) -> np.ndarray:
    """∂L/∂F in µH/N (analytic), same broadcasting as :func:`inductance_uh`.

    ∂L/∂F = λ1 F^λ2 e^(λ3 F^λ4) · (λ2/F + λ3 λ4 F^(λ4−1)).
    """
    l1, l2, l3, l4, _ = lambdas(p, pressure_mpa)
    return _slope(l1, l2, l3, l4, *_power_terms(l2, l3, l4, force_n))


def inductance_and_slope(lam, force_n) -> tuple[np.ndarray, np.ndarray]:
    """L (µH) and ∂L/∂F (µH/N) at given λ1..λ5 (``lam``: five scalars, e.g. one pressure's :func:`lambdas`, or
    an observer's with its swing gain folded in), vectorised over ``force_n``; the same expressions as
    :func:`inductance_uh` and :func:`dinductance_dforce`, computing the shared exponentials once."""
    l1, l2, l3, l4, l5 = lam
    f, f_l4, e = _power_terms(l2, l3, l4, force_n)
    return l1 * e + l5, _slope(l1, l2, l3, l4, f, f_l4, e)


@dataclass(frozen=True)
class InductanceModel:
    """The 10-parameter inductance model L(F, P); ``p`` in the paper's order p1..p10."""

    p: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.p) != N_PARAMS:
            raise ValueError(f"inductance model needs {N_PARAMS} parameters, got {len(self.p)}")
        if not all(math.isfinite(v) for v in self.p):
            raise ValueError("inductance model parameters must be finite")
        object.__setattr__(self, "p", tuple(float(v) for v in self.p))

    @property
    def array(self) -> np.ndarray:
        return np.asarray(self.p, dtype=float)

    def inductance_uh(self, force_n, pressure_mpa) -> np.ndarray:
        """L(F, P) in µH."""
        return inductance_uh(self.array, force_n, pressure_mpa)

    def dinductance_dforce(self, force_n, pressure_mpa) -> np.ndarray:
        """∂L/∂F in µH/N."""
        return dinductance_dforce(self.array, force_n, pressure_mpa)

    def lambdas(self, pressure_mpa) -> np.ndarray:
        """λ1..λ5 at pressure P, shape (5,) + shape(P)."""
        return lambdas(self.array, pressure_mpa)


@dataclass(frozen=True)
class DynamicModel:
    """F = k (x − x0) + c P, with k in N/m, x0 in mm, c in N/MPa."""

    k_n_per_m: float = 38.6
    x0_mm: float = 100.0
    c_n_per_mpa: float = 1.631

    def __post_init__(self) -> None:
        for name in ("k_n_per_m", "x0_mm", "c_n_per_mpa"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"dynamic model {name} must be finite, got {v}")
        if self.k_n_per_m <= 0:
            raise ValueError(f"dynamic model stiffness must be > 0 N/m, got {self.k_n_per_m}")

    def force_n(self, length_mm, pressure_mpa):
        """Force from length and pressure (N)."""
        return self.k_n_per_m * (np.asarray(length_mm) - self.x0_mm) * 1e-3 + self.c_n_per_mpa * (
            np.asarray(pressure_mpa)
        )

    def length_mm(self, force_n, pressure_mpa):
        """Length from force and pressure (mm): x = x0 + (F − cP)/k."""
        return self.x0_mm + (np.asarray(force_n) - self.c_n_per_mpa * np.asarray(pressure_mpa)) / (
            self.k_n_per_m * 1e-3
        )

    def pressure_mpa(self, force_n, length_mm):
        """Pressure that gives force F at length x (MPa) — the controller's feedforward."""
        return (np.asarray(force_n) - self.k_n_per_m * (np.asarray(length_mm) - self.x0_mm) * 1e-3) / (
            self.c_n_per_mpa
        )


def _interp_scalar(ps: tuple[float, ...], vs: tuple[float, ...], x: float) -> float:
    """np.interp's rule (piecewise linear, constant beyond the ends) for one float, without numpy."""
    if not x > ps[0]:  # also NaN → the first value
        return vs[0]
    if x >= ps[-1]:
        return vs[-1]
    i = bisect.bisect_right(ps, x)
    w = (x - ps[i - 1]) / (ps[i] - ps[i - 1])
    return vs[i - 1] + w * (vs[i] - vs[i - 1])


@dataclass(frozen=True)
class SwingGain:
    """A per-pressure gain g(P) on the model's swing, and an offset o(P) (beyond the paper, optional):

        L(F, P) = λ5(P) + o(P) + g(P)·λ1(P)·F^λ2(P)·exp(λ3(P)·F^λ4(P))

    g and o are piecewise linear through ``(pressure_mpa[i], gain[i])`` / ``offset_uh[i]`` and constant
    beyond the first and last points; no ``offset_uh`` (empty) means o = 0.  Why: the paper's λi are
    linear in P, so a swing whose amplitude depends on P in any other way leaves a residual of one sign per
    pressure level (``ptca calibrate``'s per-level mean residual), and near the peak of L(F) such an error
    moves the estimate by ~1 N or hides the peak from the observer.  ``ptca calibrate --swing-gain`` fits
    a line L − λ5 = b_k + g_k·u per calibrated pressure level (u the model's swing at the measured force);
    o(P_k) = b_k, which holds what λ5 linear in P misses at the level and the sensor's drift while it was
    recorded (one visit per level cannot tell the two apart, docs/calibration.md).
    """

    pressure_mpa: tuple[float, ...]
    gain: tuple[float, ...]
    offset_uh: tuple[float, ...] = ()

    #: gains outside this range are refused: they would mean the model does not describe the level
    GAIN_RANGE = (0.5, 2.0)
    #: |offsets| above this (µH) are refused: an offset that large is not a correction of the model
    OFFSET_MAX_UH = 1.0

    def __post_init__(self) -> None:
        ps = tuple(float(v) for v in self.pressure_mpa)
        gs = tuple(float(v) for v in self.gain)
        os_ = tuple(float(v) for v in self.offset_uh)
        if not ps or len(ps) != len(gs):
            raise ValueError("swing gain needs as many gains as pressures (at least one)")
        if os_ and len(os_) != len(ps):
            raise ValueError("swing gain offsets: one per pressure, or none")
        if not all(math.isfinite(v) for v in ps + gs + os_):
            raise ValueError("swing gain pressures, gains and offsets must be finite")
        if any(b <= a for a, b in zip(ps, ps[1:], strict=False)):
            raise ValueError("swing gain pressures must be strictly increasing")
        lo, hi = self.GAIN_RANGE
        if not all(lo <= g <= hi for g in gs):
            raise ValueError(f"swing gains must be in [{lo}, {hi}], got {[round(g, 4) for g in gs]}")
        if any(abs(o) > self.OFFSET_MAX_UH for o in os_):
            raise ValueError(f"swing gain offsets must be within +-{self.OFFSET_MAX_UH} uH")
        object.__setattr__(self, "pressure_mpa", ps)
        object.__setattr__(self, "gain", gs)
        object.__setattr__(self, "offset_uh", os_)

    def at(self, pressure_mpa: float) -> float:
        """g(P) (dimensionless), plain floats (the observer calls it once per new pressure value)."""
        return _interp_scalar(self.pressure_mpa, self.gain, pressure_mpa)

    def array(self, pressure_mpa) -> np.ndarray:
        """g(P) for an array of pressures (np.interp: the same piecewise-linear rule)."""
        return np.interp(np.asarray(pressure_mpa, dtype=float), self.pressure_mpa, self.gain)

    def offset_at(self, pressure_mpa: float) -> float:
        """o(P) (µH), plain floats; 0 without offsets."""
        return _interp_scalar(self.pressure_mpa, self.offset_uh, pressure_mpa) if self.offset_uh else 0.0

    def offset_array(self, pressure_mpa) -> np.ndarray:
        """o(P) for an array of pressures (µH)."""
        pr = np.asarray(pressure_mpa, dtype=float)
        if not self.offset_uh:
            return np.zeros(pr.shape)
        return np.interp(pr, self.pressure_mpa, self.offset_uh)
