"""Simulated sensors of the FR-PTCA rig: LDC1614, HX711 load cell, laser, pressure monitor.

Each sensor draws its noise from its own block-buffered stream of a seeded
:class:`numpy.random.Generator` (blocks of 4096 draws keep the per-sample cost at ~0.2 µs while the
sequence stays a pure function of the seed).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NoiseStream", "LDC1614", "HX711", "Laser", "PressureSensor", "ldc_code_from_uh"]

_BLOCK = 4096
_CODE_MAX = (1 << 28) - 1


class NoiseStream:
    """Standard normals and uniforms from one Generator, served one float at a time."""

    __slots__ = ("rng", "_n", "_ni", "_u", "_ui")

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._n: list[float] = []
        self._ni = 0
        self._u: list[float] = []
        self._ui = 0

    def normal(self) -> float:
        if self._ni >= len(self._n):
            self._n = self.rng.standard_normal(_BLOCK).tolist()
            self._ni = 0
        v = self._n[self._ni]
        self._ni += 1
        return v

    def uniform(self) -> float:
        if self._ui >= len(self._u):
            self._u = self.rng.random(_BLOCK).tolist()
            self._ui = 0
        v = self._u[self._ui]
        self._ui += 1
        return v


def ldc_code_from_uh(l_uh: float, fref_hz: float, tank_pf: float) -> int:
    """28-bit LDC1614 code of an LC tank: f = 1/(2π√(LC)), code = round(f·2^28/f_ref), clipped."""
    if not l_uh > 0:
        return _CODE_MAX
    f = 1.0 / (2.0 * math.pi * math.sqrt(l_uh * 1e-6 * tank_pf * 1e-12))
    code = int(round(f * (1 << 28) / fref_hz))
    return 1 if code < 1 else (_CODE_MAX if code > _CODE_MAX else code)


class LDC1614:
    """Inductance-to-digital converter: quantised 28-bit code with white noise, EMI spikes, drift.

    Noise, spikes and drift are specified in µH of equivalent inductance and added before the
    conversion to frequency, so the code is exactly what a tank of that inductance would give.
    """

    def __init__(self, cfg: dict, noise: NoiseStream, dt_s: float) -> None:
        self.fref_hz = int(cfg.get("fref_hz", 40_000_000))
        self.tank_pf = float(cfg.get("tank_pf", 330.0))
        self.noise_uh = float(cfg.get("noise_uh", 0.004))
        self.spike_prob = float(cfg.get("spike_prob", 0.0))
        self.spike_uh = float(cfg.get("spike_uh", 0.3))
        sigma = float(cfg.get("drift_sigma_uh", 0.0))
        tau = float(cfg.get("drift_tau_s", 60.0))
        # Ornstein–Uhlenbeck drift, exact discretisation: d ← a d + σ√(1−a²) n.
        self._a = math.exp(-dt_s / tau) if tau > 0 else 0.0
        self._b = sigma * math.sqrt(max(0.0, 1.0 - self._a * self._a))
        self.drift_uh = 0.0
        self._noise = noise
        self._k = 1.0 / (2.0 * math.pi) * (1 << 28) / self.fref_hz
        self.last_spike = False

    def read(self, l_uh: float) -> int:
        """One conversion of inductance ``l_uh`` (µH); returns the 28-bit code."""
        nz = self._noise
        if self._b:
            self.drift_uh = self._a * self.drift_uh + self._b * nz.normal()
        v = l_uh + self.drift_uh + self.noise_uh * nz.normal()
        self.last_spike = False
        if self.spike_prob and nz.uniform() < self.spike_prob:
            v += self.spike_uh if nz.uniform() < 0.5 else -self.spike_uh
            self.last_spike = True
        if v <= 0.0:
            return _CODE_MAX
        code = int(self._k / math.sqrt(v * 1e-6 * self.tank_pf * 1e-12) + 0.5)
        return 1 if code < 1 else (_CODE_MAX if code > _CODE_MAX else code)

    def to_uh(self, code: int) -> float:
        """Inverse conversion (same formula as :func:`actuator.protocol.inductance_uh_from_code`)."""
        f = (code & _CODE_MAX) * self.fref_hz / (1 << 28)
        return 1e6 / ((2.0 * math.pi * f) ** 2 * self.tank_pf * 1e-12)


class HX711:
    """Load-cell amplifier: converts at ``rate_sps`` and holds the value between conversions."""

    def __init__(self, cfg: dict, noise: NoiseStream, rate_sps: float | None = None) -> None:
        self.rate_sps = float(rate_sps if rate_sps is not None else cfg.get("rate_sps", 80))
        if self.rate_sps not in (10.0, 80.0):
            raise ValueError("HX711 runs at 10 or 80 SPS")
        key = "noise_n_10sps" if self.rate_sps == 10.0 else "noise_n_80sps"
        self.noise_n = float(cfg.get(key, 0.005))
        self.resolution_n = float(cfg.get("resolution_n", 0.0))
        self._period = 1.0 / self.rate_sps
        self._next = 0.0
        self.value_n = math.nan
        self._noise = noise
        self.conversions = 0

    def read(self, t_s: float, force_n: float) -> float:
        """Held output at time ``t_s`` when the true force is ``force_n`` (N)."""
        if t_s + 1e-12 >= self._next:
            v = force_n + self.noise_n * self._noise.normal()
            if self.resolution_n > 0:
                v = round(v / self.resolution_n) * self.resolution_n
            self.value_n = v
            self._next += self._period
            if self._next <= t_s:  # fell behind (first call / time jump): realign
                self._next = t_s + self._period
            self.conversions += 1
        return self.value_n


class Laser:
    """Laser displacement sensor: white noise and a resolution grid (mm)."""

    def __init__(self, cfg: dict, noise: NoiseStream) -> None:
        self.noise_mm = float(cfg.get("noise_mm", 0.02))
        self.resolution_mm = float(cfg.get("resolution_mm", 0.0))
        self._noise = noise

    def read(self, length_mm: float) -> float:
        v = length_mm + self.noise_mm * self._noise.normal()
        if self.resolution_mm > 0:
            v = round(v / self.resolution_mm) * self.resolution_mm
        return v


class PressureSensor:
    """The valve's monitor output read by an ADC of ``adc_bits`` over the valve range."""

    def __init__(self, adc_bits: int, noise_mpa: float, range_mpa: tuple[float, float],
                 noise: NoiseStream) -> None:
        self.lo, self.hi = range_mpa
        self.levels = (1 << int(adc_bits)) - 1
        self.noise_mpa = float(noise_mpa)
        self._noise = noise

    def read(self, p_mpa: float) -> float:
        v = p_mpa + self.noise_mpa * self._noise.normal()
        span = self.hi - self.lo
        u = min(max((v - self.lo) / span, 0.0), 1.0)
        return self.lo + round(u * self.levels) / self.levels * span
