"""A hysteresis-aware length estimator: length from (force, pressure) through a Prandtl–Ishlinskii
model, identified from the calibration recordings (paper Sec. V-B discusses why the linear Eq. 1
length is poor: it ignores the force–length hysteresis of Fig. 4a).

``actuator/`` has the PI operators (:mod:`actuator.hysteresis`) and the observer's seam
(:class:`actuator.observer.LengthEstimator`: ``update(force_n, pressure_mpa) -> length_mm``) but no
estimator class yet, so the identification and the streaming estimator live here, used only by
``ptca reproduce`` (an extra row of Fig. 7 / Table I).

Model (u = F − c·P, the *elastic* force: the pressure's part is additive, Fig. 4b)::

    x = b + Σ_i w_i · play_{r_i}(u) + a2·u² + a3·u³            w_i ≥ 0

The plays carry the hysteresis (length lags force on every reversal), the polynomial the coil's
stiffening.  Identification is linear least squares with ``w ≥ 0`` (``scipy.optimize.lsq_linear``)
on the taut samples (F above ``slack_fraction`` of the largest force: a slack actuator's length is
not a function of its force); ``c`` is chosen on a small grid around the dynamic model's value by
the same residual.  PI is rate independent, so the recording is decimated before the fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from actuator.hysteresis import play_outputs

__all__ = ["PILengthModel", "PILengthEstimator", "fit_pi_length"]


@dataclass(frozen=True)
class PILengthModel:
    thresholds_n: tuple[float, ...]
    weights_mm_per_n: tuple[float, ...]
    offset_mm: float
    quad_mm_per_n2: float
    cubic_mm_per_n3: float
    c_n_per_mpa: float
    rmse_mm: float = math.nan  #: fit residual on the identification data (taut samples)
    n: int = 0

    def to_json_dict(self) -> dict:
        return {"kind": "pi-length", "thresholds_n": list(self.thresholds_n),
                "weights_mm_per_n": list(self.weights_mm_per_n), "offset_mm": self.offset_mm,
                "quad_mm_per_n2": self.quad_mm_per_n2, "cubic_mm_per_n3": self.cubic_mm_per_n3,
                "c_n_per_mpa": self.c_n_per_mpa, "rmse_mm": self.rmse_mm, "n": self.n}


class PILengthEstimator:
    """Streaming estimator (the observer's ``length_estimator`` seam)."""

    def __init__(self, model: PILengthModel) -> None:
        self.model = model
        self._r = list(model.thresholds_n)
        self._w = list(model.weights_mm_per_n)
        self.reset()

    def reset(self) -> None:
        self._z: list[float] | None = None

    def update(self, force_n: float, pressure_mpa: float) -> float:
        m = self.model
        u = force_n - m.c_n_per_mpa * pressure_mpa
        z = self._z
        if z is None:
            z = self._z = [u] * len(self._r)
        x = m.offset_mm + m.quad_mm_per_n2 * u * u + m.cubic_mm_per_n3 * u * u * u
        for i, r in enumerate(self._r):
            zi = z[i]
            if zi < u - r:
                zi = u - r
            elif zi > u + r:
                zi = u + r
            z[i] = zi
            x += self._w[i] * zi
        return x


def _design(u: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    plays = play_outputs(u, thresholds, x_init=float(u[0]))
    return np.column_stack([plays, np.ones_like(u), u * u, u * u * u])


def fit_pi_length(force_n, length_mm, pressure_mpa, c_n_per_mpa: float, *, n_operators: int = 8,
                  slack_fraction: float = 0.02, max_samples: int = 20000,
                  c_grid=(0.8, 0.9, 1.0, 1.1, 1.2)) -> PILengthModel:
    """Identify :class:`PILengthModel` from a recording (arrays of one length, time order)."""
    from scipy.optimize import lsq_linear

    f, x, p = (np.asarray(a, dtype=float) for a in (force_n, length_mm, pressure_mpa))
    ok = np.isfinite(f) & np.isfinite(x) & np.isfinite(p)
    f, x, p = f[ok], x[ok], p[ok]
    step = max(1, int(math.ceil(f.size / max_samples)))
    f, x, p = f[::step], x[::step], p[::step]
    taut = f > slack_fraction * np.max(f)
    if taut.sum() < 20:
        raise ValueError("too few taut samples to identify a PI length model")
    best = None
    n_col = n_operators + 3
    lo = np.r_[np.zeros(n_operators), -np.inf, -np.inf, -np.inf]
    hi = np.full(n_col, np.inf)
    for scale in c_grid:
        c = c_n_per_mpa * scale
        u = f - c * p
        span = float(np.ptp(u[taut]))
        r = np.arange(n_operators) * (span / (2.0 * n_operators))
        a = _design(u, r)[taut]
        sol = lsq_linear(a, x[taut], bounds=(lo, hi), method="bvls")
        res = a @ sol.x - x[taut]
        rmse = float(np.sqrt(np.mean(res**2)))
        if best is None or rmse < best[0]:
            best = (rmse, c, r, sol.x)
    rmse, c, r, coef = best
    w = np.maximum(coef[:n_operators], 0.0)
    return PILengthModel(tuple(float(v) for v in r), tuple(float(v) for v in w), float(coef[n_operators]),
                         float(coef[n_operators + 1]), float(coef[n_operators + 2]), float(c), rmse,
                         int(taut.sum()))
