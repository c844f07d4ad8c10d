"""Rig fixtures: what sets the actuator's length (paper Fig. 3).

* :class:`Stage` — a stepper-driven linear stage moving toward a target at a limited speed
  (isobaric stretching, Fig. 3a); with ``movable=False`` it is the isometric fixture (length fixed).
* :class:`Isotonic` — a hanging mass (Fig. 3b, Fig. 11): damped second-order dynamics
  ``m ẍ = m g − F − b ẋ`` (semi-implicit Euler, stable at the sim step), optional random extra weights.
* :class:`Tendon` — the actuator pulls a robot's tendon: its length is set from outside
  (:meth:`Tendon.set_length`, by :mod:`sim.robot_plant`) and held between updates; alone it is a
  fixed clamp.

A fixture exposes ``length_mm`` (the actuator length during the current step) and
``advance(dt, force_n)`` (move to the next step given the actuator's force).
"""

from __future__ import annotations

import math

from sim.sensors import NoiseStream

__all__ = ["Stage", "Isotonic", "Tendon", "STAGE_TRAVEL"]

#: Stage / hard-stop travel as multiples of x0.
STAGE_TRAVEL = (0.5, 2.0)


class Stage:
    """Linear stage (``movable``) or a fixed clamp.  Speeds in mm/s, lengths in mm."""

    has_stage = True

    def __init__(self, x0_mm: float, length_mm: float, max_speed_mm_s: float = 20.0,
                 resolution_mm: float = 0.0, movable: bool = True) -> None:
        self.x0_mm = x0_mm
        self.min_mm = STAGE_TRAVEL[0] * x0_mm
        self.max_mm = STAGE_TRAVEL[1] * x0_mm
        self.length_mm = min(max(float(length_mm), self.min_mm), self.max_mm)
        self.target_mm = self.length_mm
        self.max_speed_mm_s = float(max_speed_mm_s)
        self.speed_mm_s = self.max_speed_mm_s
        self.resolution_mm = float(resolution_mm)
        self.movable = movable
        self.kind = "isobaric" if movable else "isometric"

    def set_target(self, length_mm: float, speed_mm_s: float | None = None) -> tuple[float, bool]:
        """Move toward ``length_mm`` at ``speed_mm_s`` (≤ the limit; None or ≤ 0 = the limit).

        Returns (target actually used, clamped?) — the target is clamped to the travel.
        """
        if not self.movable:
            raise ValueError("isometric fixture: the length is fixed")
        tgt = min(max(float(length_mm), self.min_mm), self.max_mm)
        if speed_mm_s is None or not speed_mm_s > 0:
            speed_mm_s = self.max_speed_mm_s
        self.speed_mm_s = min(float(speed_mm_s), self.max_speed_mm_s)
        self.target_mm = tgt
        return tgt, tgt != float(length_mm)

    def jump_to(self, length_mm: float) -> None:
        """Teleport (scripts that step the length directly, e.g. 2 % steps in data sets)."""
        self.length_mm = self.target_mm = min(max(float(length_mm), self.min_mm), self.max_mm)

    @property
    def moving(self) -> bool:
        return self.length_mm != self.target_mm

    def measured_mm(self) -> float:
        """Position the stage reports (its step count × step size)."""
        if self.resolution_mm > 0:
            return round(self.length_mm / self.resolution_mm) * self.resolution_mm
        return self.length_mm

    def advance(self, dt_s: float, force_n: float) -> None:
        d = self.target_mm - self.length_mm
        if d:
            step = self.speed_mm_s * dt_s
            self.length_mm = self.target_mm if abs(d) <= step else self.length_mm + math.copysign(step, d)


class Isotonic:
    """Hanging mass under the actuator; length from force balance with damped dynamics.

    ``extra_mass_kg`` can be set directly, or ``perturb=True`` puts random weights from
    ``masses_kg`` on/off at exponentially distributed intervals (mean ``mean_interval_s``).
    """

    has_stage = False
    kind = "isotonic"

    def __init__(self, x0_mm: float, length_mm: float, mass_kg: float, k_lin_n_per_m: float,
                 damping_ratio: float = 0.7, g: float = 9.81, perturb: bool = False,
                 masses_kg=(0.02, 0.05, 0.1), mean_interval_s: float = 4.0,
                 noise: NoiseStream | None = None) -> None:
        if not mass_kg > 0:
            raise ValueError("isotonic: mass_kg must be > 0")
        self.x0_mm = x0_mm
        self.min_mm = STAGE_TRAVEL[0] * x0_mm
        self.max_mm = STAGE_TRAVEL[1] * x0_mm
        self.length_mm = float(length_mm)
        self.velocity_mm_s = 0.0
        self.mass_kg = float(mass_kg)
        self.extra_mass_kg = 0.0
        self.g = g
        self.k_lin = k_lin_n_per_m
        self.damping_ratio = damping_ratio
        self.perturb = perturb
        self.masses_kg = tuple(masses_kg)
        self.mean_interval_s = mean_interval_s
        self._noise = noise
        self._t = 0.0
        self._next_event = self._draw_interval() if perturb else math.inf
        self.events: list[tuple[float, float]] = []  # (t_s, extra mass after the event)

    def _draw_interval(self) -> float:
        u = self._noise.uniform() if self._noise is not None else 0.5
        return -self.mean_interval_s * math.log(max(1e-12, 1.0 - u))

    @property
    def total_mass_kg(self) -> float:
        return self.mass_kg + self.extra_mass_kg

    def advance(self, dt_s: float, force_n: float) -> None:
        self._t += dt_s
        if self._t >= self._next_event:
            if self.extra_mass_kg > 0:
                self.extra_mass_kg = 0.0
            else:
                i = int(self._noise.uniform() * len(self.masses_kg)) if self._noise else 0
                self.extra_mass_kg = self.masses_kg[min(i, len(self.masses_kg) - 1)]
            self.events.append((self._t, self.extra_mass_kg))
            self._next_event = self._t + self._draw_interval()
        m = self.mass_kg + self.extra_mass_kg
        b = 2.0 * self.damping_ratio * math.sqrt(self.k_lin * m)  # N·s/m
        v = self.velocity_mm_s * 1e-3
        acc = (m * self.g - force_n - b * v) / m  # m/s²; positive = stretching
        v += acc * dt_s
        x = self.length_mm + v * 1e3 * dt_s
        if x < self.min_mm or x > self.max_mm:  # hard stop, inelastic
            x = min(max(x, self.min_mm), self.max_mm)
            v = 0.0
        self.velocity_mm_s = v * 1e3
        self.length_mm = x


class Tendon:
    """The actuator in series with a robot tendon: the length is set externally and held.

    :mod:`sim.robot_plant` calls :meth:`set_length` at every plant update (the robot's statics decide
    the length); between updates, and without a robot, the length stays where it is.  Lengths are
    clamped to the stage travel (``STAGE_TRAVEL`` × x0); ``clamped`` counts clamped updates.
    """

    has_stage = False
    kind = "tendon"

    def __init__(self, x0_mm: float, length_mm: float) -> None:
        self.x0_mm = x0_mm
        self.min_mm = STAGE_TRAVEL[0] * x0_mm
        self.max_mm = STAGE_TRAVEL[1] * x0_mm
        self.length_mm = min(max(float(length_mm), self.min_mm), self.max_mm)
        self.clamped = 0

    def set_length(self, length_mm: float) -> float:
        """Set the length for the next steps; returns the (clamped) length used."""
        x = min(max(float(length_mm), self.min_mm), self.max_mm)
        if x != length_mm:
            self.clamped += 1
        self.length_mm = x
        return x

    def advance(self, dt_s: float, force_n: float) -> None:
        pass
