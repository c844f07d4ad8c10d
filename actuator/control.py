"""Pressure control of one FR-PTCA: PID + model feedforward (paper Sec. V) — pure maths, no I/O.

The controller runs on rig time at ``rate_hz`` (20 Hz in the paper).  Every tick::

    u = clamp( u_ff + Kp·e + I + D ,  pressure_min, pressure_max )          (MPa)
    e = s · (setpoint − measured)       s = +1 in FORCE mode (more pressure → more force),
                                        s = −1 in LENGTH mode (more pressure → shorter actuator)
    I ← I + Ki·e                        conditional integration: skipped while u is saturated and e
                                        pushes further into the limit (or back-calculation)
    D = −Kd · s · (y_k − y_{k−1})        derivative on the measurement: no kick on a setpoint step
    u_ff = DynamicModel.pressure_mpa(F, x)    F = k (x − x0) + c P solved for P:
        FORCE  (isometric, x held):  F = setpoint, x = the fixture length
        LENGTH (isotonic, load W):   F = W,        x = setpoint

Gains are **discrete per-tick gains** (the paper's Arduino-style loop: the integral is a plain sum of
errors, the derivative a plain difference), in MPa per unit of error — N in FORCE mode, mm in LENGTH
mode. Why per tick: with the paper's dynamic model (k = 38.6 N/m, c = 1.631 N/MPa) the LENGTH-mode plant
gain is c/k ≈ 42 mm/MPa, so Kp = 0.027 gives a loop gain ≈ 1.14 and Ki = 0.001 per tick an integral rate
≈ 0.85 /s at 20 Hz. A linear analysis predicts an RMSE reduction over open loop of ≈ 70 % at 0.05 Hz and
≈ 55 % at 0.2 Hz — the trend and size of the paper's Table I (78 % / 63 % with the laser); a simulated
plant with 15 % pressure-gain and 10 % stiffness mismatch and a 0.15 s valve lag (tests/test_control.py)
gives 51 % / 47 %. Read as per-second gains, the integral rate would be 0.04 /s (a 24 s time constant)
and the same simulation gives only 45 % / 36 %. In FORCE mode
the same numbers give a loop gain of only Kp·c ≈ 0.044: the feedback is mostly the slow integral (≈ 0.03
/s), which still removes the static part of the model error (the same simulated plant: 49 % / 38 % RMSE
reduction at 0.05 / 0.2 Hz; Table I: 77 % / 42 %). :meth:`ControllerConfig.matched` rescales the gains
so FORCE mode gets the LENGTH-mode loop gain (see ``docs/control.md``).

``Feedback`` selects the paper's three strategies: ``OPEN_LOOP`` (feedforward only, the measurement
is ignored), ``SENSOR`` (load cell / laser) and ``SELF_SENSING`` (the observer's estimate); the last
two are the same maths, the label says where ``measured`` comes from.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from actuator.model import DynamicModel

__all__ = [
    "ControlMode",
    "Feedback",
    "AntiWindup",
    "ControllerConfig",
    "ControllerState",
    "Controller",
    "Sine",
    "Triangle",
    "Step",
    "make_trajectory",
    "PAPER_KP",
    "PAPER_KI",
    "PAPER_KD",
]

PAPER_KP = 0.027
PAPER_KI = 0.001
PAPER_KD = 0.003


class ControlMode(Enum):
    FORCE = "force"  #: isometric: length held, regulate force (N)
    LENGTH = "length"  #: isotonic: constant load, regulate length (mm)


class Feedback(Enum):
    OPEN_LOOP = "open_loop"  #: feedforward only
    SENSOR = "sensor"  #: external sensor (load cell / laser)
    SELF_SENSING = "self_sensing"  #: the hybrid observer's estimate


class AntiWindup(Enum):
    CONDITIONAL = "conditional"  #: do not integrate while saturated in the error's direction
    BACK_CALCULATION = "back_calculation"  #: I += Ki e + Kt (u_sat − u_unsat)


@dataclass(frozen=True)
class ControllerConfig:
    """Controller settings (validated).  Gains are per tick, see the module docstring."""

    kp: float = PAPER_KP  #: MPa per unit error
    ki: float = PAPER_KI  #: MPa per unit error per tick
    kd: float = PAPER_KD  #: MPa per unit change of the measurement per tick
    rate_hz: float = 20.0
    pressure_min_mpa: float = 0.0
    pressure_max_mpa: float = 0.65
    mode: ControlMode = ControlMode.FORCE
    feedback: Feedback = Feedback.SELF_SENSING
    feedforward: bool = True
    dynamic: DynamicModel = field(default_factory=DynamicModel)
    #: FORCE mode: fixture length for the feedforward when update() gets no ``length_mm`` (None → x0).
    fixed_length_mm: float | None = None
    #: LENGTH mode: load for the feedforward when update() gets no ``load_n`` (None → 0 N).
    load_n: float | None = None
    anti_windup: AntiWindup = AntiWindup.CONDITIONAL
    #: Back-calculation tracking gain per tick (fraction of the saturation excess fed back), in (0, 1].
    tracking_gain: float = 0.5
    #: First-order smoothing of the D term: 0 = none, else D ← a·D_prev + (1 − a)·D_new, a in [0, 1).
    derivative_smoothing: float = 0.0
    #: Ticks further apart than this (a data gap) restart the derivative.
    max_gap_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        lo, hi = self.pressure_min_mpa, self.pressure_max_mpa
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"pressure limits must be finite with min < max, got [{lo}, {hi}]")
        for name in ("fixed_length_mm", "load_n"):
            v = getattr(self, name)
            if v is not None and not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v}")
        if not 0 < self.tracking_gain <= 1:
            raise ValueError(f"tracking_gain must be in (0, 1], got {self.tracking_gain}")
        if not 0 <= self.derivative_smoothing < 1:
            raise ValueError(f"derivative_smoothing must be in [0, 1), got {self.derivative_smoothing}")
        if not self.max_gap_s > 0:
            raise ValueError(f"max_gap_s must be > 0, got {self.max_gap_s}")
        # Accept the enums' string values too (configuration files, command messages).
        object.__setattr__(self, "mode", ControlMode(self.mode))
        object.__setattr__(self, "feedback", Feedback(self.feedback))
        object.__setattr__(self, "anti_windup", AntiWindup(self.anti_windup))

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def direction(self) -> float:
        """Sign of ∂measured/∂pressure: +1 for force, −1 for length (with c > 0)."""
        s = 1.0 if self.dynamic.c_n_per_mpa >= 0 else -1.0
        return s if self.mode is ControlMode.FORCE else -s

    def per_second(self) -> tuple[float, float, float]:
        """The equivalent continuous gains (Kp, Ki per second, Kd in seconds) at ``rate_hz``."""
        return self.kp, self.ki * self.rate_hz, self.kd / self.rate_hz

    @classmethod
    def matched(cls, mode: ControlMode | str, dynamic: DynamicModel | None = None, **kw) -> ControllerConfig:
        """The paper's gains, rescaled so the loop gain is the one they give in LENGTH mode.

        LENGTH mode: the paper's gains unchanged.  FORCE mode: gains × 1/(k·1e-3) (N/mm), so that
        Kp·c equals the LENGTH-mode Kp·c/k (≈ 1.14 with the paper's model).
        """
        dynamic = dynamic or DynamicModel()
        mode = ControlMode(mode)
        scale = 1.0 if mode is ControlMode.LENGTH else 1.0 / (dynamic.k_n_per_m * 1e-3)
        base = {"kp": PAPER_KP * scale, "ki": PAPER_KI * scale, "kd": PAPER_KD * scale}
        base.update(kw)
        return cls(mode=mode, dynamic=dynamic, **base)

    def with_(self, **changes) -> ControllerConfig:
        return replace(self, **changes)


@dataclass(frozen=True)
class ControllerState:
    """What the last tick computed (for telemetry and tests)."""

    t_s: float
    setpoint: float
    measured: float
    error: float
    feedforward_mpa: float
    p_mpa: float
    i_mpa: float
    d_mpa: float
    output_mpa: float
    saturated: bool
    measurement_missing: bool


class Controller:
    """PID + feedforward pressure controller; call :meth:`due` with each sample's rig time and
    :meth:`update` when it says so (it also works called at any instants: one call = one tick)."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config or ControllerConfig()
        self.reset()

    def reset(self) -> None:
        """Forget the integral, the derivative memory and the schedule."""
        self._integral = 0.0
        self._d = 0.0
        self._last_y: float | None = None
        self._last_t: float | None = None
        self._next_t: float | None = None
        self._last_u = self._clamp(self.config.pressure_min_mpa)
        self.ticks = 0
        self.missing_measurements = 0
        self.state: ControllerState | None = None

    # ---------------------------------------------------------------------------------- schedule
    def due(self, t_s: float) -> bool:
        """True when a tick is due at rig time ``t_s`` (the first call is always due)."""
        if self._next_t is None:
            return True
        return t_s >= self._next_t - 1e-6 * self.config.period_s

    def _advance_schedule(self, t_s: float) -> None:
        period = self.config.period_s
        if self._next_t is None or t_s < self._next_t - period:  # first tick, or time went back
            self._next_t = t_s + period
            return
        self._next_t += period
        if self._next_t <= t_s + 1e-6 * period:  # fell behind (gap): resynchronise, no burst
            self._next_t = t_s + period

    # ------------------------------------------------------------------------------- feedforward
    def feedforward(self, setpoint: float, *, length_mm: float | None = None,
                    load_n: float | None = None) -> float:
        """Unclamped model pressure for ``setpoint`` (0 when feedforward is off)."""
        cfg = self.config
        if not cfg.feedforward:
            return 0.0
        dyn = cfg.dynamic
        with np.errstate(over="ignore", invalid="ignore"):  # absurd inputs give inf: update() drops it
            if cfg.mode is ControlMode.FORCE:
                x = _finite_or(length_mm, cfg.fixed_length_mm, dyn.x0_mm)
                return float(dyn.pressure_mpa(setpoint, x))
            w = _finite_or(load_n, cfg.load_n, 0.0)
            return float(dyn.pressure_mpa(w, setpoint))

    def _clamp(self, u: float) -> float:
        return min(max(u, self.config.pressure_min_mpa), self.config.pressure_max_mpa)

    # ------------------------------------------------------------------------------------ update
    def update(self, t_s: float, setpoint: float, measured: float | None, *, length_mm: float | None = None,
               load_n: float | None = None) -> float:
        """One tick: the pressure command (MPa), always finite and within the limits.

        ``measured`` is the force (N) or length (mm) from the sensor or the observer; None or NaN
        (a dropout) holds the integral and skips P and D for this tick.  ``length_mm`` (FORCE mode:
        the fixture length) and ``load_n`` (LENGTH mode: the hanging load) feed the feedforward.
        """
        cfg = self.config
        if not math.isfinite(setpoint):
            raise ValueError(f"setpoint must be finite, got {setpoint}")
        if not math.isfinite(t_s):
            raise ValueError(f"t_s must be finite, got {t_s}")
        self._advance_schedule(t_s)
        self.ticks += 1
        ff = self.feedforward(setpoint, length_mm=length_mm, load_n=load_n)
        if not math.isfinite(ff):
            ff = 0.0
        s = cfg.direction
        y = math.nan if measured is None else float(measured)
        missing = not math.isfinite(y)
        gap = self._last_t is not None and t_s - self._last_t > cfg.max_gap_s
        self._last_t = t_s

        if cfg.feedback is Feedback.OPEN_LOOP:
            u = self._clamp(ff)
            self._last_u = u
            self.state = ControllerState(t_s, setpoint, y, math.nan, ff, 0.0, 0.0, 0.0, u,
                                         u != ff, missing)
            return u

        if missing:
            self.missing_measurements += 1
            u = self._clamp(ff + self._integral)
            self._last_u = u
            self.state = ControllerState(t_s, setpoint, y, math.nan, ff, 0.0, self._integral, 0.0, u,
                                         u != ff + self._integral, True)
            return u

        e = s * (setpoint - y)
        p_term = cfg.kp * e
        if self._last_y is None or gap:
            d_new = 0.0
        else:
            d_new = -cfg.kd * s * (y - self._last_y)
        a = cfg.derivative_smoothing
        self._d = a * self._d + (1 - a) * d_new if self._last_y is not None and not gap else d_new
        self._last_y = y

        lo, hi = cfg.pressure_min_mpa, cfg.pressure_max_mpa
        if cfg.anti_windup is AntiWindup.CONDITIONAL:
            i_try = self._integral + cfg.ki * e
            u_try = ff + p_term + i_try + self._d
            if (u_try > hi and e > 0) or (u_try < lo and e < 0):
                i_try = self._integral  # saturated and pushing further: freeze the integral
            self._integral = i_try
            u_raw = ff + p_term + self._integral + self._d
        else:
            u_raw = ff + p_term + self._integral + self._d
            excess = self._clamp(u_raw) - u_raw
            self._integral += cfg.ki * e + cfg.tracking_gain * excess
        # The integral can never need more than the whole valve span.
        span = hi - lo
        self._integral = min(max(self._integral, -span), span)
        u = self._clamp(u_raw)
        if not math.isfinite(u):  # pragma: no cover - all terms are finite by construction
            u = self._last_u
        self._last_u = u
        self.state = ControllerState(t_s, setpoint, y, e, ff, p_term, self._integral, self._d, u,
                                     u != u_raw, False)
        return u

    @property
    def integral_mpa(self) -> float:
        return self._integral

    @property
    def last_output_mpa(self) -> float:
        return self._last_u


def _finite_or(*values: float | None) -> float:
    for v in values:
        if v is not None and math.isfinite(v):
            return float(v)
    return 0.0


# ------------------------------------------------------------------------------------- trajectories
@dataclass(frozen=True)
class _Periodic:
    frequency_hz: float
    amplitude: float
    offset: float = 0.0
    phase_rad: float = 0.0
    start_s: float = 0.0  #: before this the reference is ``offset``

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "amplitude", "offset", "phase_rad", "start_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.frequency_hz < 0:
            raise ValueError(f"frequency_hz must be >= 0, got {self.frequency_hz}")

    def _wave(self, angle: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __call__(self, t_s):
        t = np.asarray(t_s, dtype=float)
        tau = np.maximum(t - self.start_s, 0.0)
        wave = self._wave(2 * np.pi * self.frequency_hz * tau + self.phase_rad)
        out = np.where(t < self.start_s, self.offset, self.offset + self.amplitude * wave)
        return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class Sine(_Periodic):
    """offset + amplitude · sin(2π f (t − start) + phase)."""

    def _wave(self, angle):
        return np.sin(angle)


@dataclass(frozen=True)
class Triangle(_Periodic):
    """A triangle wave in phase with :class:`Sine` (same zero crossings and peaks), linear between."""

    def _wave(self, angle):
        return (2 / np.pi) * np.arcsin(np.clip(np.sin(angle), -1.0, 1.0))


@dataclass(frozen=True)
class Step:
    """A step from ``offset`` to ``offset + amplitude`` at ``start_s``; with ``frequency_hz > 0`` it
    repeats: ``offset + amplitude`` during the first half of each period after ``start_s``, ``offset``
    during the second half (a square wave)."""

    amplitude: float
    offset: float = 0.0
    start_s: float = 0.0
    frequency_hz: float = 0.0

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "amplitude", "offset", "start_s"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.frequency_hz < 0:
            raise ValueError(f"frequency_hz must be >= 0, got {self.frequency_hz}")

    def __call__(self, t_s):
        t = np.asarray(t_s, dtype=float)
        on = t >= self.start_s
        if self.frequency_hz > 0:
            frac = np.mod((t - self.start_s) * self.frequency_hz, 1.0)
            on = on & (frac < 0.5)
        out = np.where(on, self.offset + self.amplitude, self.offset)
        return float(out) if out.ndim == 0 else out


def make_trajectory(kind: str, frequency_hz: float, amplitude: float, offset: float = 0.0,
                    **kw) -> Callable[[float], float]:
    """``'sine'``, ``'triangle'`` or ``'step'`` reference (Table I uses sine and triangle at 0.2 and
    0.05 Hz)."""
    kind = kind.lower()
    if kind == "sine":
        return Sine(frequency_hz, amplitude, offset, **kw)
    if kind == "triangle":
        return Triangle(frequency_hz, amplitude, offset, **kw)
    if kind == "step":
        return Step(amplitude, offset, frequency_hz=frequency_hz, **kw)
    raise ValueError(f"unknown trajectory {kind!r} (sine, triangle, step)")
