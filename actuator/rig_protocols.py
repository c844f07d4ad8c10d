"""The paper's recording protocols run on a rig over its serial port: the recordings `ptca calibrate`,
`ptca estimate` and `ptca noise` take (``ptca record``, docs/calibration.md § 0).

* ``isobaric`` (Sec. III-B / IV-B, the calibration set): at each pressure level, the actuator is stretched
  from a zero-force state to ``top_frac`` × x0 and back in steps of ``step_frac`` × x0, ``cycles`` times,
  dwelling ``dwell_s`` at each step; the start is found on the rig itself (a slack length, where the load
  cell reads at most ``zero_force_n``, then ``slack_frac`` × x0 below it: :meth:`ProtocolRunner.zero_force_start`).
* ``fig7`` (Sec. V-A, the validation run): one continuous stretch cycle from that start to ``top_frac`` × x0
  and back per level, the pressure stepped after each cycle.
* ``isometric`` (Sec. III-B, Fig. 4b): at fixed lengths 100–170 % of x0, the pressure cycled between 0 and
  0.66 MPa in 0.02 MPa steps, five times (ptca reproduce's held-out set).
* ``rest`` (for ``ptca noise``): the stage held, the pressure held, for ``duration_s``.

Every SAMPLE the rig sends is written as it arrives (the recording CSV contract plus the commanded pressure,
the stage target and the protocol's level / cycle), so an interrupted run keeps what it recorded.  Waits are
in *rig* time (the SAMPLE clock), so a simulated rig running faster than real time runs the protocol faster
too; each wait also has a wall-clock limit.  Whatever ends the run — its end, an error, Ctrl-C — the valve is
commanded to 0 MPa before the port is closed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from actuator import protocol as p
from actuator.errors import PtcaError
from actuator.recording import STANDARD_COLUMNS, RecordingWriter
from actuator.transport import RigClient

__all__ = ["PAPER_LEVELS_MPA", "Isobaric", "Fig7", "Isometric", "Rest", "ProtocolError", "ProtocolRunner", "COLUMNS",
           "COLUMN_KINDS"]

#: the paper's pressure levels: 0 to 0.65 MPa in 0.05 MPa steps (Sec. III-B)
PAPER_LEVELS_MPA = tuple(round(0.05 * i, 2) for i in range(14))
#: the recording's columns: the contract's five, then what the protocol commanded
COLUMNS = (*STANDARD_COLUMNS, "setpoint_MPa", "stage_target_mm", "level", "cycle", "status")
#: a rig that sends no SAMPLE for this long (wall time, s) ends the run
_SILENT_S = 5.0
#: one letter per column for RecordingWriter.append_values (g float, d int)
COLUMN_KINDS = "gggggggddd"


class ProtocolError(PtcaError):
    """The rig could not do what the protocol asked (the message says what, and where the data is)."""


def _check(cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(what)


def _check_motion(proto) -> None:
    """The fields every stage protocol has."""
    _check(proto.x0_mm > 0 and math.isfinite(proto.x0_mm), "x0_mm must be > 0")
    _check(proto.cycles >= 1, "cycles must be >= 1")
    _check(proto.dwell_s >= 0, "dwell_s must be >= 0")
    _check(proto.speed_mm_s > 0 and math.isfinite(proto.speed_mm_s), "speed_mm_s must be > 0")
    _check(proto.max_force_n > 0, "max_force_n must be > 0")


@dataclass(frozen=True)
class Isobaric:
    """Isobaric stretching sweeps (the calibration set).  Lengths as fractions of ``x0_mm``."""

    x0_mm: float = 100.0
    levels_mpa: tuple[float, ...] = PAPER_LEVELS_MPA
    cycles: int = 3
    step_frac: float = 0.02
    top_frac: float = 1.70
    dwell_s: float = 0.2
    speed_mm_s: float = 20.0
    settle_s: float = 1.0
    zero_force_n: float = 0.02
    min_frac: float = 0.5
    #: the sweeps start this far (fraction of x0) below the first slack length found going down, so that they
    #: start slack and load from below, as a stretch from the zero-force state does: going down, the force
    #: reaches zero on the unloading branch, up to ~12 mm above the actuator's free length on the simulated
    #: rig (whose force-length loop is ~15 mm wide at zero force)
    slack_frac: float = 0.1
    #: a load-cell reading above this ends the run (stage halted, valve vented): the paper's actuators reach
    #: 4.6 N at 0.65 MPa and 170 %; a wrong x0 or a stuck stage would go on stretching
    max_force_n: float = 6.0

    def __post_init__(self) -> None:
        _check_motion(self)
        _check(len(self.levels_mpa) > 0 and all(0.0 <= v < 2.0 for v in self.levels_mpa),
               "levels_mpa: one or more pressures in [0, 2) MPa")
        _check(0.0 < self.step_frac <= 0.5, "step_frac must be in (0, 0.5]")
        _check(self.min_frac < 1.0 < self.top_frac <= 3.0, "top_frac must be in (1, 3] and min_frac < 1")
        _check(self.settle_s >= 0, "settle_s must be >= 0")
        _check(0 < self.zero_force_n < self.max_force_n, "need 0 < zero_force_n < max_force_n")
        _check(0.0 <= self.slack_frac <= 0.5, "slack_frac must be in [0, 0.5]")


@dataclass(frozen=True)
class Fig7(Isobaric):
    """The Fig. 7 validation run: one continuous cycle per level (``cycles`` per level, default 1)."""

    cycles: int = 1
    speed_mm_s: float = 10.0
    settle_s: float = 0.5


@dataclass(frozen=True)
class Isometric:
    """Pressure cycles at fixed lengths (Sec. III-B, Fig. 4b; ptca reproduce's held-out set): at each length
    (fractions of ``x0_mm``, reached vented), the pressure stepped 0 → ``top_mpa`` → 0 in ``step_mpa`` steps,
    ``cycles`` times, dwelling ``dwell_s`` at each."""

    x0_mm: float = 100.0
    lengths_frac: tuple[float, ...] = tuple(round(1.0 + 0.05 * i, 2) for i in range(15))
    cycles: int = 5
    top_mpa: float = 0.66
    step_mpa: float = 0.02
    dwell_s: float = 0.2
    speed_mm_s: float = 20.0
    max_force_n: float = 6.0

    def __post_init__(self) -> None:
        _check_motion(self)
        _check(len(self.lengths_frac) > 0 and all(0.3 <= v <= 3.0 for v in self.lengths_frac),
               "lengths_frac: one or more fractions of x0 in [0.3, 3]")
        _check(0.0 < self.step_mpa <= self.top_mpa < 2.0, "need 0 < step_mpa <= top_mpa < 2 MPa")

    def path_mpa(self) -> list[float]:
        """One cycle's pressures after 0: up to ``top_mpa`` and back down to 0."""
        n = int(round(self.top_mpa / self.step_mpa))
        up = [round(min(self.top_mpa, i * self.step_mpa), 6) for i in range(n + 1)]
        if up[-1] < self.top_mpa:
            up.append(self.top_mpa)
        return up[1:] + up[-2::-1]


@dataclass(frozen=True)
class Rest:
    """The actuator at rest: pressure and stage held for ``duration_s`` (a ``ptca noise`` recording)."""

    pressure_mpa: float = 0.3
    duration_s: float = 120.0
    settle_s: float = 2.0
    length_mm: float | None = None  # None: where the stage is

    def __post_init__(self) -> None:
        _check(0.0 <= self.pressure_mpa < 2.0, "pressure_mpa must be in [0, 2) MPa")
        _check(self.duration_s > 0 and math.isfinite(self.duration_s), "duration_s must be > 0")
        _check(self.settle_s >= 0, "settle_s must be >= 0")
        _check(self.length_mm is None or (self.length_mm > 0 and math.isfinite(self.length_mm)),
               "length_mm must be > 0")


@dataclass
class _Context:
    setpoint_mpa: float = 0.0
    stage_target_mm: float = math.nan
    level: int = -1
    cycle: int = -1
    errors: list = field(default_factory=list)


class ProtocolRunner:
    """Runs protocols on a connected :class:`RigClient`, writing every sample to ``writer``.

    ``progress(fraction, message)`` is called as the protocol advances (fraction of its estimated rig
    time).  ``wall_factor``: a wait may take this many times its rig time in wall time (plus 10 s) before it
    is an error — a rig that stops sending, or a stage that does not move."""

    def __init__(self, client: RigClient, writer: RecordingWriter, *,
                 progress: Callable[[float, str], None] | None = None, wall_factor: float = 3.0) -> None:
        self.rig = client
        self.info = client.info
        if self.info is None:
            raise ProtocolError("the rig is not connected (no HELLO_REPLY)")
        self.writer = writer
        self.progress = progress
        self.wall_factor = wall_factor
        self.ctx = _Context()
        self.last: p.Sample | None = None
        self.t_rig_s = math.nan  # rig time of the last sample, s since the first
        self._unwrap = p.Unwrapper(32)
        self._t0_us: int | None = None
        self._boot = self.info.boot_id
        self._planned_s = 1.0
        self._done_s = 0.0
        self.max_force_n = math.inf  # set by run_sweeps from the protocol
        self._slack_mm = 0.0  # the last level's first slack length going down (zero_force_start)

    # ---------------------------------------------------------------- samples
    def _take(self, timeout_s: float) -> p.Sample | None:
        frame = self.rig.recv(timeout_s)
        if isinstance(frame, p.Error):
            try:
                code = p.ErrorCode(frame.code).name
            except ValueError:
                code = str(frame.code)
            if frame.code in (p.ErrorCode.STAGE_OUT_OF_RANGE, p.ErrorCode.PRESSURE_CLAMPED,
                              p.ErrorCode.NOT_SUPPORTED, p.ErrorCode.REFUSED_STOPPED, p.ErrorCode.BAD_VALUE):
                raise ProtocolError(f"the rig refused a command: {code} (detail {frame.detail:g})")
            return None
        if not isinstance(frame, p.Sample):
            return None
        if self.rig.info is not None and self.rig.info.boot_id != self._boot:
            raise ProtocolError("the rig rebooted during the protocol (its valve and stage were reset)")
        t = self._unwrap(frame.t_us)
        if self._t0_us is None:
            self._t0_us = t
        t_s = (t - self._t0_us) * 1e-6
        if self.last is not None and not t_s > self.t_rig_s:
            return None  # a repeated or out-of-order time stamp: the recording's t_s must increase
        ind = frame.inductance_uh
        if not math.isfinite(ind):
            ind = self.info.inductance_uh(frame.ldc_code)
        c = self.ctx
        self.writer.append_values((t_s, ind, frame.pressure_mpa, frame.force_n, frame.length_mm, c.setpoint_mpa,
                                   c.stage_target_mm, c.level, c.cycle, int(frame.status)))
        if frame.force_n > self.max_force_n:  # NaN (no load cell) passes; the sample is in the file
            raise ProtocolError(f"the load cell reads {frame.force_n:.2f} N at {frame.length_mm:.1f} mm, above the "
                                f"{self.max_force_n:g} N limit (--max-force-n; is --x0-mm right?)")
        self.last, self.t_rig_s = frame, t_s
        return frame

    def wait(self, rig_s: float, until: Callable[[p.Sample], bool] | None = None, what: str = "") -> p.Sample:
        """Record for ``rig_s`` seconds of rig time, or until ``until(sample)`` is true (then ``rig_s`` is the
        limit: :class:`ProtocolError` naming ``what`` when it passes)."""
        start = self.t_rig_s if self.last is not None else 0.0
        last_rx = time.monotonic()
        wall_end = last_rx + self.wall_factor * rig_s + 10.0
        while True:
            s = self._take(0.5)
            now = time.monotonic()
            if s is None:
                if now - last_rx > _SILENT_S:
                    raise ProtocolError(f"no samples from the rig for {now - last_rx:.0f} s"
                                        + (f" while waiting for {what}" if what else ""))
                continue
            last_rx = now
            if until is not None and until(s):
                return s
            if self.t_rig_s - start >= rig_s:
                if until is not None:
                    raise ProtocolError(f"{what}: not reached within {rig_s:.1f} s")
                return s
            if now > wall_end:
                raise ProtocolError(f"the rig's clock advanced only {self.t_rig_s - start:.1f} s in "
                                    f"{self.wall_factor * rig_s + 10.0:.0f} s of wall time" +
                                    (f" while waiting for {what}" if what else ""))

    def _advance(self, rig_s: float, msg: str) -> None:
        self._done_s += rig_s
        if self.progress is not None:
            self.progress(min(1.0, self._done_s / self._planned_s), msg)

    # ---------------------------------------------------------------- actions
    def pressure(self, mpa: float, settle_s: float) -> None:
        """Command ``mpa``, wait until the measured pressure is within 0.01 MPa of it, then ``settle_s``."""
        limit = self.info.pressure_limit_mpa
        if math.isfinite(limit) and mpa > limit + 1e-9:
            raise ProtocolError(f"pressure level {mpa:g} MPa is above the rig's limit {limit:g} MPa")
        self.ctx.setpoint_mpa = mpa
        self.rig.set_pressure(mpa)
        if self.info.capabilities & p.Capability.PRESSURE_SENSOR:
            self.wait(10.0, lambda s: abs(s.pressure_mpa - mpa) <= 0.01, f"the pressure {mpa:g} MPa")
        self.wait(settle_s)

    def move_to(self, length_mm: float, speed_mm_s: float, dwell_s: float = 0.0) -> None:
        """Stage to ``length_mm`` at ``speed_mm_s``; wait until it is there (STAGE_MOVING clear), then dwell."""
        self.ctx.stage_target_mm = length_mm
        here = self.last.length_mm if self.last is not None and math.isfinite(self.last.length_mm) else length_mm
        limit = 2.0 * abs(length_mm - here) / speed_mm_s + 2.0
        self.rig.stage_target(length_mm, speed_mm_s)
        # the first samples after the command may predate it: wait for the stage to report the target
        moving = int(p.SampleStatus.STAGE_MOVING)
        # (0.5 mm: a laser's noise, not the stage's steps, sets how close "there" reads)
        self.wait(limit, lambda s: not int(s.status) & moving and not abs(s.length_mm - length_mm) > 0.5,
                  f"the stage at {length_mm:.2f} mm")
        if dwell_s > 0:
            self.wait(dwell_s)

    def zero_force_start(self, proto: Isobaric) -> float:
        """The start of this level's sweeps, found on the rig, and the stage left there.

        The search begins at the last level's slack length (or where the stage is, if longer), on the stretch
        grid (multiples of ``step_frac`` × x0): if the actuator is loaded there the stage steps down until the
        load cell reads at most ``zero_force_n``; if it is slack there (the first level with the stage short,
        or a level below the last) it steps up until loaded and takes the last slack length.  The sweeps then
        start ``slack_frac`` × x0 below that length (never below ``min_frac`` × x0): slack, past the
        force-length loop, so that they load from below as a stretch "from a zero-force state" does.  (The loop
        is wide at zero force: on the simulated rig, 100 mm at 0 MPa going down from a stretch, 90-95 mm
        going up from 80 mm; the free length is 100 mm.)"""
        step = proto.step_frac * proto.x0_mm
        lo = math.ceil((proto.min_frac * proto.x0_mm - 1e-9) / step) * step
        top = proto.top_frac * proto.x0_mm + 1e-9
        here = self.last.length_mm if self.last is not None and math.isfinite(self.last.length_mm) else proto.x0_mm
        x = max(math.floor(max(here, self._slack_mm) / step + 1e-9) * step, lo)
        if self._slack_at(x, proto):
            while x + step <= top and self._slack_at(x + step, proto):
                x += step
        else:
            while x - step >= lo - 1e-9:
                x -= step
                if self._slack_at(x, proto):
                    break
        self._slack_mm = x
        start = max(x - int(round(proto.slack_frac / proto.step_frac)) * step, lo)
        if abs(self.last.length_mm - start) > 0.5:
            self.move_to(start, proto.speed_mm_s, dwell_s=proto.dwell_s)
        return start

    def _slack_at(self, x_mm: float, proto: Isobaric) -> bool:
        self.move_to(x_mm, proto.speed_mm_s, dwell_s=max(proto.dwell_s, 0.3))  # fresh HX711 conversions
        f = self.last.force_n
        if not math.isfinite(f):
            raise ProtocolError("the load cell reads NaN: the isobaric protocol needs force readings")
        return f <= proto.zero_force_n

    # ---------------------------------------------------------------- protocols
    def _need(self, *caps: p.Capability) -> None:
        missing = [c.name for c in caps if not self.info.capabilities & c]
        if missing:
            raise ProtocolError(f"rig {self.info.rig_id!r} lacks {', '.join(missing)}, which this protocol needs")

    def run_sweeps(self, proto: Isobaric, *, continuous: bool) -> None:
        """The isobaric sweeps (stepped) or the Fig. 7 cycles (continuous), level by level."""
        self._need(p.Capability.STAGE, p.Capability.LOADCELL, p.Capability.LDC, p.Capability.VALVE)
        self.max_force_n = proto.max_force_n
        x0, top = proto.x0_mm, proto.top_frac * proto.x0_mm
        span = top - proto.min_frac * x0
        per_cycle = 2 * span / proto.speed_mm_s
        if not continuous:
            per_cycle += 2 * (span / (proto.step_frac * x0)) * proto.dwell_s
        self._planned_s = len(proto.levels_mpa) * (proto.settle_s + 2.0 + proto.cycles * per_cycle)
        for i, mpa in enumerate(proto.levels_mpa):
            self.ctx.level, self.ctx.cycle = i, -1
            self.pressure(mpa, proto.settle_s)
            start = self.zero_force_start(proto)
            for c in range(proto.cycles):
                self.ctx.cycle = c
                if continuous:
                    self.move_to(top, proto.speed_mm_s)
                    self.move_to(start, proto.speed_mm_s)
                else:
                    n = int(round((top - start) / (proto.step_frac * x0)))
                    pts = [start + j * proto.step_frac * x0 for j in range(n + 1)]
                    for x in pts[1:] + pts[-2::-1]:
                        self.move_to(x, proto.speed_mm_s, proto.dwell_s)
                self._advance(per_cycle, f"level {i + 1}/{len(proto.levels_mpa)} ({mpa:g} MPa), "
                                         f"cycle {c + 1}/{proto.cycles}")
            self._advance(proto.settle_s + 2.0, f"level {i + 1}/{len(proto.levels_mpa)} done")
        self.ctx.level = self.ctx.cycle = -1
        self.pressure(0.0, 0.5)

    def run_isometric(self, proto: Isometric) -> None:
        """Pressure cycles at each fixed length (the stage moves between lengths with the valve vented)."""
        self._need(p.Capability.STAGE, p.Capability.LOADCELL, p.Capability.LDC, p.Capability.VALVE)
        self.max_force_n = proto.max_force_n
        path = proto.path_mpa()
        per_cycle = len(path) * (proto.dwell_s + 0.1)
        self._planned_s = len(proto.lengths_frac) * (3.0 + proto.cycles * per_cycle)
        for i, frac in enumerate(proto.lengths_frac):
            self.ctx.level, self.ctx.cycle = i, -1
            self.pressure(0.0, 0.5)
            self.move_to(frac * proto.x0_mm, proto.speed_mm_s, dwell_s=1.0)
            for c in range(proto.cycles):
                self.ctx.cycle = c
                for mpa in path:
                    self.pressure(mpa, proto.dwell_s)
                self._advance(per_cycle, f"length {i + 1}/{len(proto.lengths_frac)} ({frac:g} x0), "
                                         f"cycle {c + 1}/{proto.cycles}")
            self._advance(3.0, f"length {i + 1}/{len(proto.lengths_frac)} done")
        self.ctx.level = self.ctx.cycle = -1
        self.pressure(0.0, 0.5)

    def run_rest(self, proto: Rest) -> None:
        """Hold the stage and the pressure for ``duration_s`` (after ``settle_s``)."""
        self._need(p.Capability.LDC, p.Capability.VALVE)
        self._planned_s = proto.settle_s + proto.duration_s
        if proto.length_mm is not None:
            self._need(p.Capability.STAGE)
            self.move_to(proto.length_mm, 10.0)
        self.pressure(proto.pressure_mpa, proto.settle_s)
        self._advance(proto.settle_s, "settled")
        self.ctx.level = 0
        end = self.t_rig_s + proto.duration_s
        while self.t_rig_s < end:
            chunk = min(1.0, end - self.t_rig_s)
            self.wait(chunk)
            self._advance(chunk, f"at rest, {max(0.0, end - self.t_rig_s):.0f} s left")
        self.ctx.level = -1

    def vent(self, *, halt: bool = False) -> None:
        """Valve to 0 MPa; with ``halt`` (a run that did not finish) a STOP too, which also halts a moving
        stage (and latches the rig until the next HELLO).  Best effort: the port may already be gone."""
        self.ctx.setpoint_mpa = 0.0
        try:
            self.rig.set_pressure(0.0)
            if halt:
                self.rig.stop()
        except PtcaError:
            pass
