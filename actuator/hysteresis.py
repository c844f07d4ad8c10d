"""Rate-independent Prandtl–Ishlinskii (PI) hysteresis — pure maths, no I/O.

A PI operator is a weighted sum of *play* (backlash) operators plus an offset::

    z_i(t) = max(x(t) − r_i, min(x(t) + r_i, z_i(t⁻)))        (play with threshold r_i ≥ 0)
    y(t)   = b + Σ_i w_i · z_i(t)                              (weights w_i ≥ 0)

A play with r = 0 is the identity, so ``w`` at ``r = 0`` is the linear (elastic) part.  Properties
the tests check, all of which follow from the play operator's definition:

* rate independence: the output depends on the *sequence of input values*, not on time;
* return-point memory / wiping-out (a Preisach property PI has): after a minor loop closes, the
  output is back on the branch it left;
* monotone input (between reversals) → monotone output, because every ``w_i ≥ 0``.

The paper (Sec. III-A, Fig. 4a) reads the FR-PTCA's force–length loops as Preisach-type hysteresis;
PI is the simplest Preisach subclass with an analytic inverse, so :mod:`sim.physics` uses it for the
simulated actuator and the actuator core can use it for a hysteresis-aware length estimator.

Conventions: arrays are float64; thresholds are sorted ascending when a model is built; the
*relaxed* initial state at input ``x`` is every ``z_i = x`` (the actuator rested at ``x``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "PIModel",
    "PIOperator",
    "play_step",
    "play_outputs",
    "pi_response",
    "fit_pi",
    "default_thresholds",
]


def play_step(x: float, z: float, r: float) -> float:
    """One step of a play operator with threshold ``r``: new state from input ``x`` and state ``z``."""
    lo = x - r
    if z < lo:
        return lo
    hi = x + r
    if z > hi:
        return hi
    return z


@dataclass(frozen=True)
class PIModel:
    """y = offset + Σ weights[i] · play_{thresholds[i]}(x); thresholds ≥ 0, weights ≥ 0."""

    thresholds: tuple[float, ...]
    weights: tuple[float, ...]
    offset: float = 0.0

    def __post_init__(self) -> None:
        r = [float(v) for v in self.thresholds]
        w = [float(v) for v in self.weights]
        if len(r) != len(w) or not r:
            raise ValueError("PI model needs as many weights as thresholds (at least one)")
        if any(not math.isfinite(v) or v < 0 for v in r):
            raise ValueError("PI thresholds must be finite and >= 0")
        if any(not math.isfinite(v) for v in w):
            raise ValueError("PI weights must be finite")
        if not math.isfinite(self.offset):
            raise ValueError("PI offset must be finite")
        order = sorted(range(len(r)), key=r.__getitem__)
        object.__setattr__(self, "thresholds", tuple(r[i] for i in order))
        object.__setattr__(self, "weights", tuple(w[i] for i in order))
        object.__setattr__(self, "offset", float(self.offset))

    @property
    def n(self) -> int:
        """Number of play operators."""
        return len(self.thresholds)

    @property
    def total_weight(self) -> float:
        """Σ w_i: the slope of the output far from any reversal (all plays moving)."""
        return float(sum(self.weights))

    def relaxed_state(self, x: float = 0.0) -> np.ndarray:
        """State of every play after resting at input ``x``: all ``z_i = x``."""
        return np.full(self.n, float(x))

    def output(self, z) -> float:
        """Output for a state vector ``z``."""
        return self.offset + float(np.dot(self.weights, z))

    def operator(self, x_init: float = 0.0, z0=None) -> PIOperator:
        """A streaming operator starting relaxed at ``x_init`` (or at explicit play states ``z0``)."""
        return PIOperator(self, x_init=x_init, z0=z0)

    def response(self, x, x_init: float | None = None, z0=None) -> np.ndarray:
        """Batch output for the input sequence ``x`` (see :func:`pi_response`)."""
        return pi_response(self, x, x_init=x_init, z0=z0)

    def inverse(self) -> PIModel:
        """The exact inverse PI operator (Krasnosel'skii–Pokrovskii).

        Requires the smallest threshold to be 0 with a positive weight (the operator is then
        strictly increasing) and all weights ≥ 0.  With W_i = Σ_{j≤i} w_j::

            r'_i = Σ_{j≤i} w_j (r_i − r_j),  w'_0 = 1/w_0,  w'_i = −w_i / (W_i W_{i−1}),  b' = 0

        applied to ``y − offset``.  The inverse of an operator relaxed at ``x`` is relaxed at
        ``y(x) − offset``: use :meth:`inverse_operator` to get that pairing right.
        Note the inverse's weights (i ≥ 1) are ≤ 0: it is a PI operator in form, not a fitted one.
        """
        r, w = self.thresholds, self.weights
        if r[0] != 0.0 or w[0] <= 0.0:
            raise ValueError("PI inverse needs a threshold-0 play with a positive weight")
        if any(v < 0 for v in w):
            raise ValueError("PI inverse needs non-negative weights")
        cum = np.cumsum(w)
        r_inv, w_inv = [0.0], [1.0 / w[0]]
        for i in range(1, self.n):
            r_inv.append(float(sum(w[j] * (r[i] - r[j]) for j in range(i + 1))))
            w_inv.append(-w[i] / (cum[i] * cum[i - 1]))
        # Ties in r (w_i = 0 or equal thresholds) keep the order; PIModel sorts stably.
        return _RawPI(tuple(r_inv), tuple(w_inv), 0.0)

    def inverse_operator(self, x_init: float = 0.0) -> PIOperator:
        """Streaming inverse: ``update(y)`` returns x, paired with a forward operator relaxed at x_init."""
        inv = self.inverse()
        y0 = self.offset + self.total_weight * x_init
        return _InverseOperator(inv, self.offset, y0 - self.offset)


class _RawPI(PIModel):
    """A PI model whose weights may be negative (only the analytic inverse builds one)."""

    def __post_init__(self) -> None:  # same checks minus the sign of w (kept finite)
        if len(self.thresholds) != len(self.weights):
            raise ValueError("PI model needs as many weights as thresholds")
        object.__setattr__(self, "thresholds", tuple(float(v) for v in self.thresholds))
        object.__setattr__(self, "weights", tuple(float(v) for v in self.weights))


class PIOperator:
    """Streaming PI operator: ``update(x) -> y`` keeps the play states between calls.

    The per-step code uses plain floats (``math``-speed), so one call costs a few µs for ~10 plays.
    """

    __slots__ = ("model", "_r", "_w", "_b", "z", "x", "y")

    def __init__(self, model: PIModel, x_init: float = 0.0, z0=None) -> None:
        self.model = model
        self._r = list(model.thresholds)
        self._w = list(model.weights)
        self._b = model.offset
        self.reset(x_init, z0)

    def reset(self, x_init: float = 0.0, z0=None) -> None:
        """Relax at ``x_init`` (all plays at ``x_init``), or set the play states ``z0`` explicitly."""
        if z0 is None:
            self.z = [float(x_init)] * len(self._r)
            self.x = float(x_init)
        else:
            z = [float(v) for v in z0]
            if len(z) != len(self._r):
                raise ValueError(f"state needs {len(self._r)} values, got {len(z)}")
            self.z = z
            self.x = float(x_init)
        self.y = self._b + sum(w * z for w, z in zip(self._w, self.z, strict=True))

    @property
    def state(self) -> np.ndarray:
        """Copy of the play states."""
        return np.array(self.z)

    def update(self, x: float) -> float:
        """Feed one input value, return the output."""
        z = self.z
        y = self._b
        for i, r in enumerate(self._r):
            zi = z[i]
            lo = x - r
            if zi < lo:
                zi = lo
            else:
                hi = x + r
                if zi > hi:
                    zi = hi
            z[i] = zi
            y += self._w[i] * zi
        self.x = x
        self.y = y
        return y


class _InverseOperator(PIOperator):
    """Inverse PI: input y (absolute), output x."""

    __slots__ = ("_y_off",)

    def __init__(self, inv: PIModel, y_offset: float, z_init: float) -> None:
        self._y_off = y_offset
        super().__init__(inv, x_init=z_init)

    def update(self, y: float) -> float:  # noqa: D401 - same contract, input is y
        return super().update(y - self._y_off)


def play_outputs(x, thresholds, x_init: float | None = None, z0=None) -> np.ndarray:
    """Play states for the input sequence ``x``: array (len(x), len(thresholds)).

    Initial state: ``z0`` if given, else relaxed at ``x_init`` (default: ``x[0]``).
    """
    x = np.asarray(x, dtype=float)
    r = np.asarray(thresholds, dtype=float)
    if x.ndim != 1:
        raise ValueError("input must be one-dimensional")
    out = np.empty((x.size, r.size))
    if z0 is not None:
        z = np.array(z0, dtype=float)
    else:
        z = np.full(r.size, float(x[0] if x_init is None and x.size else (x_init or 0.0)))
    # Python loop over time (the play is sequential), vectorised over operators.
    for t, xt in enumerate(x.tolist()):
        z = np.minimum(np.maximum(z, xt - r), xt + r)
        out[t] = z
    return out


def pi_response(model: PIModel, x, x_init: float | None = None, z0=None) -> np.ndarray:
    """Batch PI output for the input sequence ``x`` (initial state as in :func:`play_outputs`)."""
    z = play_outputs(x, model.thresholds, x_init=x_init, z0=z0)
    return model.offset + z @ np.asarray(model.weights)


def default_thresholds(x, n_operators: int) -> np.ndarray:
    """``n_operators`` thresholds evenly spaced on [0, half the input range): r_i = i·R/(2n)."""
    x = np.asarray(x, dtype=float)
    span = float(np.max(x) - np.min(x)) if x.size else 0.0
    return np.arange(n_operators) * (span / (2.0 * n_operators))


def fit_pi(x, y, n_operators: int = 10, thresholds=None, x_init: float | None = None,
           fit_offset: bool = True) -> PIModel:
    """Least-squares PI identification with non-negative weights (``scipy.optimize.lsq_linear``).

    Thresholds default to :func:`default_thresholds` (first one 0, so a linear part is always
    available); the plays start relaxed at ``x_init`` (default ``x[0]``).  The offset is free when
    ``fit_offset``, else 0.  Returns the model; its residual is ``y − model.response(x)``.
    """
    from scipy.optimize import lsq_linear

    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1 or x.size < 2:
        raise ValueError("x and y must be 1-D arrays of the same length (>= 2)")
    if n_operators < 1:
        raise ValueError("need at least one play operator")
    r = default_thresholds(x, n_operators) if thresholds is None else np.asarray(thresholds, float)
    a = play_outputs(x, r, x_init=x_init)
    lo = np.zeros(r.size)
    hi = np.full(r.size, np.inf)
    if fit_offset:
        a = np.hstack([a, np.ones((x.size, 1))])
        lo = np.append(lo, -np.inf)
        hi = np.append(hi, np.inf)
    sol = lsq_linear(a, y, bounds=(lo, hi), method="bvls", lsmr_tol="auto")
    w = np.maximum(sol.x[: r.size], 0.0)
    b = float(sol.x[-1]) if fit_offset else 0.0
    return PIModel(tuple(r.tolist()), tuple(w.tolist()), b)
