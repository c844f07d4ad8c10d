"""Virtual serial rigs: the firmware's protocol (docs/protocol.md) around a simulated plant.

* :class:`VirtualRig` — the device side of one rig: decodes host frames (HELLO, SET_PRESSURE,
  STAGE_TARGET, STOP, HEARTBEAT), answers ACK/ERROR/HELLO_REPLY, streams SAMPLE frames and a
  RIG_HEARTBEAT per second, runs the 250 ms host watchdog that vents the valve, and can reboot.
  It is attached to a pseudo-terminal (:meth:`VirtualRig.open_pty`) or to an in-process
  :class:`actuator.transport.PipeTransport` (:meth:`VirtualRig.open_pipe`).
* :class:`RigBench` — several rigs stepped together (one :class:`sim.plant.PlantGroup`, so their
  inductance sensors share a crosstalk matrix).
* :class:`Pacer` — one thread stepping every bench against absolute ``time.monotonic`` deadlines
  (``speed`` × real time), waking early on pty input so commands are answered at once; it records
  how late each step started (jitter) and counts deadline misses.

Ground truth stays on this side: ``rig.last_reading`` / ``rig.readings`` / ``on_reading`` callbacks
and the ``--truth-dir`` CSVs; SAMPLE frames carry only what a real rig measures.

Fast in-process use (no threads, no sleeping)::

    rig = VirtualRig(RigConfig(id="a1", fixture="isometric"))
    host = rig.open_pipe()                 # PipeTransport, host end; replies are synchronous
    client = RigClient(host); client.connect()
    client.set_pressure(0.4); rig.run_for(0.5)   # 250 samples are now queued in ``host``
"""

from __future__ import annotations

import math
import os
import random
import select
import signal
import sys
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from actuator import protocol as p
from actuator.errors import PtcaError
from actuator.transport import PipeTransport
from sim.fixtures import Stage
from sim.plant import PlantGroup, Reading, RigConfig, RigPlant

__all__ = ["FIRMWARE_VERSION", "VirtualRig", "RigBench", "Pacer", "PacerStats", "load_config",
           "RigFileConfig", "main_rig"]

FIRMWARE_VERSION = "ptca-sim 0.1"
S = p.SampleStatus
_MIN_RATE, _MAX_RATE = 10, 500
_WD, _STOPPED = int(S.WATCHDOG_TRIPPED), int(S.STOPPED)
_OVERP, _MOVING = int(S.OVERPRESSURE), int(S.STAGE_MOVING)
_CLAMPED, _TXO, _HOST = int(S.SETPOINT_CLAMPED), int(S.TX_OVERFLOW), int(S.HOST_SEEN)


class _RigPipeEnd(PipeTransport):
    """Device end of a pipe whose incoming bytes are handled by the rig at once (in the sender's
    thread), so a host call such as ``RigClient.connect()`` is answered without a rig thread."""

    def __init__(self, rig: VirtualRig) -> None:
        super().__init__("device")
        self._rig = rig

    def _on_bytes(self, data: bytes) -> None:
        self._rig.receive_bytes(data)


class VirtualRig:
    """Device side of one simulated rig (see module doc).

    ``plant`` defaults to a fresh :class:`RigPlant` of ``cfg``; a :class:`RigBench` passes the plants
    of its group.  ``watchdog_scale`` multiplies the watchdog and heartbeat periods in rig time
    (the pacer sets it to ``speed`` so they stay 250 ms / 1 s of wall time).
    """

    def __init__(self, cfg: RigConfig, plant: RigPlant | None = None, *, in_group: bool = False) -> None:
        self.cfg = cfg
        self.plant = plant if plant is not None else RigPlant(cfg)
        self._in_group = in_group
        self._lock = threading.RLock()
        self._boot_rng = random.Random(cfg.seed * 7919 + 17)
        self.watchdog_scale = 1.0
        self.readings: deque[Reading] | None = None
        self.on_reading: list[Callable[[Reading], None]] = []
        self.last_reading: Reading | None = None
        self._write: Callable[[bytes], None] | None = None
        self._pty: tuple[int, int] | None = None
        self.pty_path: str | None = None
        self._pipe: _RigPipeEnd | None = None
        fx = self.plant.fixture
        self._stage_fx = fx if isinstance(fx, Stage) else None
        st = 0
        if cfg.loadcell:
            st |= int(S.LOADCELL_PRESENT)
        if self._length_present:
            st |= int(S.LENGTH_PRESENT)
        if not cfg.ldc:
            st |= int(S.LDC_ERROR)
        self._static_status = st
        self._boot()

    # ---- lifecycle -------------------------------------------------------------------------------
    def _boot(self) -> None:
        self.boot_id = self._boot_rng.getrandbits(32)
        self.encoder = p.FrameEncoder()
        self.decoder = p.FrameDecoder()
        self.host_seen = False
        self.stopped = False
        self.watchdog_tripped = False
        self.setpoint_clamped = False
        self.overpressure = False
        self.tx_overflow = False
        self.rx_ok = self.rx_bad = self.tx_dropped = self.watchdog_trips = 0
        self.frames_tx = 0
        rate = min(int(round(self.cfg.sample_rate_hz)), _MAX_RATE)
        self._decim = max(1, int(round(self.plant.cfg.sample_rate_hz / rate)))
        self._since_sample = self._decim - 1  # first step after boot emits a sample
        self._last_rx_t = self.plant.t_s
        self._next_hb_t = self.plant.t_s + 1.0
        self.plant.vent()

    def reboot(self) -> None:
        """Simulate a rig reset: new boot id, seq restarts, session forgotten, valve vented."""
        with self._lock:
            self._boot()

    @property
    def sample_rate_hz(self) -> float:
        """Actual SAMPLE rate (the physics rate divided by an integer)."""
        return self.plant.cfg.sample_rate_hz / self._decim

    @property
    def t_us(self) -> int:
        return int(round(self.plant.t_s * 1e6)) & 0xFFFFFFFF

    def info(self, nonce: int = 0) -> p.HelloReply:
        """The HELLO_REPLY this rig sends."""
        c = self.cfg
        cap = p.Capability.VALVE | p.Capability.SIMULATED
        if c.ldc:
            cap |= p.Capability.LDC
        if c.loadcell:
            cap |= p.Capability.LOADCELL
        if self._length_present:
            cap |= p.Capability.LENGTH
        if isinstance(self.plant.fixture, Stage) and self.plant.fixture.movable:
            cap |= p.Capability.STAGE
        if c.pressure_sensor:
            cap |= p.Capability.PRESSURE_SENSOR
        if c.inductance_on_rig:
            cap |= p.Capability.INDUCTANCE_ON_RIG
        ldc = self.plant.ldc
        return p.HelloReply(nonce=nonce, boot_id=self.boot_id, firmware_version=FIRMWARE_VERSION,
                            rig_id=c.id.encode()[:16].decode("utf-8", "ignore"),
                            sample_rate_hz=int(round(self.sample_rate_hz)), capabilities=cap,
                            ldc_fref_hz=ldc.fref_hz if ldc else 0,
                            ldc_tank_pf=ldc.tank_pf if ldc else math.nan,
                            pressure_limit_mpa=c.pressure_limit_mpa, watchdog_ms=p.WATCHDOG_MS)

    @property
    def _length_present(self) -> bool:
        return self.plant.laser is not None or isinstance(self.plant.fixture, Stage)

    # ---- links -----------------------------------------------------------------------------------
    def open_pipe(self) -> PipeTransport:
        """Attach to a new in-process pipe; returns the host end (not yet open)."""
        with self._lock:
            host = PipeTransport("host")
            dev = _RigPipeEnd(self)
            host.peer, dev.peer = dev, host
            dev.open()
            self._pipe = dev

            def write(data: bytes, dev=dev) -> None:
                dev.send_raw(data)

            self._write = write
            return host

    def open_pty(self) -> str:
        """Attach to a new pseudo-terminal (raw mode); returns the device path for the host."""
        with self._lock:
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            # We keep the slave open so the master never sees a hangup when the host closes it.
            self._pty = (master, slave)
            self.pty_path = os.ttyname(slave)

            def write(data: bytes, fd=master) -> None:
                if os.write(fd, data) < len(data):  # pty buffer full: the tail is lost (host resyncs)
                    raise BlockingIOError("pty buffer full")

            self._write = write
            return self.pty_path

    @property
    def fileno(self) -> int | None:
        """The pty master (for select), or None."""
        return self._pty[0] if self._pty else None

    def poll_pty(self) -> int:
        """Read and handle whatever the host wrote to the pty; returns the byte count."""
        if self._pty is None:
            return 0
        n = 0
        while True:
            try:
                data = os.read(self._pty[0], 4096)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            n += len(data)
            self.receive_bytes(data)
        return n

    def close(self) -> None:
        with self._lock:
            self._write = None
            if self._pty is not None:
                for fd in self._pty:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                self._pty = None
            if self._pipe is not None:
                self._pipe.close()
                self._pipe = None

    def _send(self, frame: p.Frame) -> None:
        data = self.encoder.encode(frame)  # seq is consumed even when the frame is dropped
        w = self._write
        if w is None:
            return
        try:
            w(data)
            self.frames_tx += 1
        except (BlockingIOError, InterruptedError, OSError, PtcaError):
            self.tx_dropped += 1
            self.tx_overflow = True

    # ---- host → rig ------------------------------------------------------------------------------
    def receive_bytes(self, data: bytes) -> None:
        """Bytes from the host: frame, check and handle them (answers are sent immediately)."""
        with self._lock:
            st = self.decoder.stats
            before = (st.bad_cobs, st.bad_crc, st.bad_length, st.unknown_type, st.bad_version, st.overlong)
            frames = self.decoder.feed(data)
            after = (st.bad_cobs, st.bad_crc, st.bad_length, st.unknown_type, st.bad_version, st.overlong)
            if after != before:
                d = [a - b for a, b in zip(after, before, strict=True)]
                self.rx_bad += sum(d)
                for count, code in zip(d[1:5], (p.ErrorCode.BAD_CRC, p.ErrorCode.BAD_LENGTH,
                                               p.ErrorCode.UNKNOWN_TYPE, p.ErrorCode.BAD_VERSION),
                                       strict=True):
                    if count:
                        detail = float(p.PROTOCOL_VERSION) if code == p.ErrorCode.BAD_VERSION else math.nan
                        self._send(p.Error(code=code, detail=detail))
            for f in frames:
                self.handle_frame(f)

    def handle_frame(self, f: p.Frame) -> None:
        """Apply one decoded host frame (protocol §5)."""
        with self._lock:
            if int(f.TYPE) not in p.HOST_TO_RIG:
                self.rx_bad += 1
                self._send(p.Error(code=p.ErrorCode.UNKNOWN_TYPE, ref_type=int(f.TYPE), ref_seq=f.seq))
                return
            self.rx_ok += 1
            self._last_rx_t = self.plant.t_s
            if isinstance(f, p.Hello):
                self._hello(f)
            elif isinstance(f, p.SetPressure):
                self._set_pressure(f)
            elif isinstance(f, p.StageTarget):
                self._stage(f)
            elif isinstance(f, p.Stop):
                self.plant.vent()
                if isinstance(self.plant.fixture, Stage) and self.plant.fixture.movable:
                    self.plant.fixture.target_mm = self.plant.fixture.length_mm
                self.stopped = True
                self._ack(f)
            # HEARTBEAT: feeds the watchdog only.

    def _ack(self, f: p.Frame) -> None:
        self._send(p.Ack(acked_type=int(f.TYPE), acked_seq=f.seq))

    def _err(self, f: p.Frame, code: p.ErrorCode, detail: float = math.nan) -> None:
        self._send(p.Error(code=code, ref_type=int(f.TYPE), ref_seq=f.seq, detail=detail))

    def _hello(self, f: p.Hello) -> None:
        if f.sample_rate_hz:
            rate = min(max(int(f.sample_rate_hz), _MIN_RATE), _MAX_RATE)
            self._decim = max(1, int(round(self.plant.cfg.sample_rate_hz / rate)))
        self.host_seen = True
        self.stopped = False
        self._send(self.info(f.nonce))

    def _set_pressure(self, f: p.SetPressure) -> None:
        v = f.pressure_mpa
        if self.stopped:
            return self._err(f, p.ErrorCode.REFUSED_STOPPED, v)
        if not math.isfinite(v):
            return self._err(f, p.ErrorCode.BAD_VALUE, v)
        _, clamped = self.plant.set_pressure(v)
        self.watchdog_tripped = False
        self.overpressure = False
        self.setpoint_clamped = clamped
        if clamped:
            self._err(f, p.ErrorCode.PRESSURE_CLAMPED, v)
        else:
            self._ack(f)

    def _stage(self, f: p.StageTarget) -> None:
        fx = self.plant.fixture
        if not (isinstance(fx, Stage) and fx.movable):
            return self._err(f, p.ErrorCode.NOT_SUPPORTED)
        if self.stopped:
            return self._err(f, p.ErrorCode.REFUSED_STOPPED, f.length_mm)
        if not math.isfinite(f.length_mm):
            return self._err(f, p.ErrorCode.BAD_VALUE, f.length_mm)
        if not (math.isfinite(f.speed_mm_s) and f.speed_mm_s > 0):
            return self._err(f, p.ErrorCode.BAD_VALUE, f.speed_mm_s)
        _, clamped = fx.set_target(f.length_mm, f.speed_mm_s)
        if clamped:
            self._err(f, p.ErrorCode.STAGE_OUT_OF_RANGE, f.length_mm)
        else:
            self._ack(f)

    # ---- stepping --------------------------------------------------------------------------------
    def step(self, n: int = 1) -> Reading | None:
        """Advance this rig's own plant ``n`` steps (not for rigs of a :class:`RigBench`)."""
        if self._in_group:
            raise RuntimeError("this rig belongs to a RigBench: step the bench")
        r = None
        for _ in range(n):
            with self._lock:
                r = self.plant.step()
                self.after_step(r)
        return r

    def run_for(self, seconds: float) -> Reading | None:
        """Step for ``seconds`` of rig time, as fast as possible."""
        return self.step(max(1, int(round(seconds * self.plant.cfg.sample_rate_hz))))

    def after_step(self, r: Reading) -> None:
        """Rig-side logic after the physics step: watchdog, protection, SAMPLE and heartbeat."""
        self.last_reading = r
        if self.readings is not None:
            self.readings.append(r)
        for cb in self.on_reading:
            cb(r)
        t = r.t_s
        if self.host_seen and not self.watchdog_tripped and \
                t - self._last_rx_t > p.WATCHDOG_MS * 1e-3 * self.watchdog_scale:
            self.plant.vent()
            self.watchdog_tripped = True
            self.watchdog_trips += 1
        if not self.overpressure and r.pressure_mpa == r.pressure_mpa and \
                r.pressure_mpa > self.cfg.pressure_limit_mpa + 0.05:
            self.plant.vent()
            self.overpressure = True
        self._since_sample += 1
        if self._since_sample >= self._decim:
            self._since_sample = 0
            self._send_sample(r)
        if t >= self._next_hb_t:
            self._next_hb_t += 1.0 * self.watchdog_scale
            self._send(p.RigHeartbeat(t_us=self.t_us, status=self.status(),
                                      rx_ok=min(self.rx_ok, 0xFFFF), rx_bad=min(self.rx_bad, 0xFFFF),
                                      tx_dropped=min(self.tx_dropped, 0xFFFF),
                                      watchdog_trips=min(self.watchdog_trips, 0xFFFF)))

    def status(self) -> int:
        """Current ``SampleStatus`` bits (as an int; the codec packs ints)."""
        s = self._static_status
        if self.watchdog_tripped:
            s |= _WD
        if self.stopped:
            s |= _STOPPED
        if self.overpressure:
            s |= _OVERP
        fx = self._stage_fx
        if fx is not None and fx.length_mm != fx.target_mm:
            s |= _MOVING
        if self.setpoint_clamped:
            s |= _CLAMPED
        if self.tx_overflow:
            s |= _TXO
        if self.host_seen:
            s |= _HOST
        return s

    def _send_sample(self, r: Reading) -> None:
        status = self.status()
        self.tx_overflow = False
        ind = r.inductance_uh if self.cfg.inductance_on_rig else math.nan
        self._send(p.Sample(t_us=self.t_us, ldc_code=int(r.ldc_code) if self.cfg.ldc else 0,
                            inductance_uh=ind, pressure_mpa=r.pressure_mpa,
                            pressure_setpoint_mpa=self.plant.valve.setpoint_mpa, force_n=r.force_n,
                            length_mm=r.length_mm, status=status))


class RigBench:
    """Rigs stepped together: one :class:`PlantGroup` (shared crosstalk matrix) + a VirtualRig each."""

    def __init__(self, configs: Sequence[RigConfig], crosstalk=None) -> None:
        ids = [c.id for c in configs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"duplicate rig ids in {ids}")
        self.group = PlantGroup.from_configs(list(configs), crosstalk)
        self.rigs = [VirtualRig(c, pl, in_group=True) for c, pl in zip(configs, self.group.plants,
                                                                      strict=True)]
        self.dt_s = self.group.plants[0].dt_s

    def rig(self, rig_id: str) -> VirtualRig:
        for r in self.rigs:
            if r.cfg.id == rig_id:
                return r
        raise KeyError(rig_id)

    def step(self, n: int = 1) -> None:
        rigs = self.rigs
        locks = [r._lock for r in rigs]
        for _ in range(n):
            for lk in locks:
                lk.acquire()
            try:
                for r, reading in zip(rigs, self.group.step(), strict=True):
                    r.after_step(reading)
            finally:
                for lk in locks:
                    lk.release()

    def run_for(self, seconds: float) -> None:
        self.step(max(1, int(round(seconds / self.dt_s))))

    def close(self) -> None:
        for r in self.rigs:
            r.close()


@dataclass
class PacerStats:
    """Pacing figures: lateness of each step's start behind its deadline (s)."""

    steps: int = 0
    misses: int = 0  # steps started more than one period late
    lateness_s: deque = field(default_factory=lambda: deque(maxlen=200_000))

    def summary(self) -> dict:
        import numpy as np

        lat = np.asarray(self.lateness_s) if self.lateness_s else np.zeros(1)
        return {"steps": self.steps, "misses": self.misses,
                "p50_ms": float(np.percentile(lat, 50) * 1e3), "p99_ms": float(np.percentile(lat, 99) * 1e3),
                "max_ms": float(lat.max() * 1e3)}


class Pacer:
    """Steps benches at ``speed`` × real time against absolute monotonic deadlines, one thread.

    Between deadlines it waits in ``select`` on the rigs' pty masters, so host commands are handled
    as they arrive.  A step that starts more than one period late counts as a miss; the pacer then
    catches up (steps back to back) to keep rig time locked to wall time.
    """

    def __init__(self, benches: Sequence[RigBench], speed: float = 1.0) -> None:
        if not speed > 0:
            raise ValueError("speed must be > 0")
        self.benches = list(benches)
        self.speed = float(speed)
        for b in self.benches:
            for r in b.rigs:
                r.watchdog_scale = self.speed
        self.stats = PacerStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Pacer:
        self._thread = threading.Thread(target=self.run, name="ptca-sim-pacer", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def run(self, duration_s: float | None = None) -> None:
        benches = self.benches
        periods = [b.dt_s / self.speed for b in benches]
        rigs = [r for b in benches for r in b.rigs]
        fds = {r.fileno: r for r in rigs if r.fileno is not None}
        t0 = time.monotonic()
        k = [1] * len(benches)
        nxt = [t0 + pd for pd in periods]
        end = math.inf if duration_s is None else t0 + duration_s
        st = self.stats
        stop = self._stop
        while not stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            i = min(range(len(nxt)), key=nxt.__getitem__)
            due = nxt[i]
            if now < due:
                if fds:
                    try:
                        ready, _, _ = select.select(list(fds), [], [], due - now)
                    except InterruptedError:
                        continue
                    for fd in ready:
                        fds[fd].poll_pty()
                else:
                    stop.wait(due - now)
                continue
            late = now - due
            st.lateness_s.append(late)
            st.steps += 1
            if late > periods[i]:
                st.misses += 1
                # Catching up: still take the host's frames before each step, else the steps run
                # back to back with the host's commands waiting unread and the watchdog (rig time)
                # trips although the host was never silent.
                if fds:
                    try:
                        ready, _, _ = select.select(list(fds), [], [], 0)
                    except InterruptedError:
                        ready = []
                    for fd in ready:
                        fds[fd].poll_pty()
            benches[i].step()
            k[i] += 1
            nxt[i] = t0 + k[i] * periods[i]


# ---- config files --------------------------------------------------------------------------------
@dataclass
class RigFileConfig:
    """A parsed rig config file: rigs, the crosstalk group, speed."""

    rigs: list[RigConfig]
    crosstalk_ids: list[str]
    crosstalk: list[list[float]] | None
    speed: float = 1.0

    def benches(self) -> list[RigBench]:
        """One bench for the crosstalk group (all rigs by default) plus one per other rig."""
        by_id = {r.id: r for r in self.rigs}
        group = [by_id[i] for i in self.crosstalk_ids]
        out = []
        if group:
            # Rigs coupled by crosstalk must share a rate; others get their own bench.
            out.append(RigBench(group, self.crosstalk))
        out += [RigBench([r]) for r in self.rigs if r.id not in self.crosstalk_ids]
        return out


def load_config(path: str | os.PathLike[str]) -> RigFileConfig:
    """Read a rig config (JSON, or TOML by extension .toml); raises :class:`PtcaError` on bad input.

    Format (docs/sim.md)::

        speed = 1.0
        [[rig]]            # or "rigs": [...] in JSON
        id = "a1"
        fixture = "isometric"        # isometric | isobaric | isotonic
        x0_mm = 100
        sensors = ["ldc", "loadcell", "pressure"]    # + "laser"
        seed = 1
        sample_rate_hz = 500
        [crosstalk]
        rigs = ["a1", "a2"]          # default: every rig, in file order
        matrix = [[0, 0.01], [0.02, 0]]
    """
    import json

    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise PtcaError(f"cannot read rig config {path}: {exc.strerror or exc}") from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib

            doc = tomllib.loads(text)
        else:
            doc = json.loads(text)
    except ValueError as exc:
        raise PtcaError(f"{path}: not valid {'TOML' if path.suffix == '.toml' else 'JSON'}: {exc}") from None
    if not isinstance(doc, dict):
        raise PtcaError(f"{path}: top level must be a table/object")
    raw = doc.get("rig", doc.get("rigs"))
    if not isinstance(raw, list) or not raw:
        raise PtcaError(f"{path}: needs a non-empty list of rigs ('rig' tables or 'rigs' array)")
    rigs = []
    for i, d in enumerate(raw):
        if not isinstance(d, dict):
            raise PtcaError(f"{path}: rig #{i + 1} must be a table")
        try:
            rigs.append(RigConfig.from_dict(d))
        except (TypeError, ValueError) as exc:
            raise PtcaError(f"{path}: rig #{i + 1} ({d.get('id', '?')}): {exc}") from None
    ids = [r.id for r in rigs]
    if len(set(ids)) != len(ids):
        raise PtcaError(f"{path}: duplicate rig ids {ids}")
    ct = doc.get("crosstalk") or {}
    ct_ids = list(ct.get("rigs", ids)) if ct else ids
    unknown = set(ct_ids) - set(ids)
    if unknown:
        raise PtcaError(f"{path}: crosstalk names unknown rigs {sorted(unknown)}")
    matrix = ct.get("matrix")
    if matrix is not None:
        n = len(ct_ids)
        if len(matrix) != n or any(len(row) != n for row in matrix):
            raise PtcaError(f"{path}: crosstalk matrix must be {n}x{n} for rigs {ct_ids}")
        if any(matrix[i][i] != 0 for i in range(n)):
            raise PtcaError(f"{path}: crosstalk matrix diagonal must be 0")
    rates = {r.sample_rate_hz for r in rigs if r.id in ct_ids}
    if len(rates) > 1:
        if matrix is not None:
            raise PtcaError(f"{path}: rigs coupled by crosstalk must share sample_rate_hz")
        ct_ids = []  # no coupling: every rig on its own bench
    speed = float(doc.get("speed", 1.0))
    if not speed > 0:
        raise PtcaError(f"{path}: speed must be > 0")
    return RigFileConfig(rigs, ct_ids, matrix, speed)


class _TruthWriter:
    """Streams a rig's readings (measurements + truth) to CSV during a run."""

    def __init__(self, path: Path) -> None:
        from sim.datasets import COLUMNS

        self.fh = open(path, "w", buffering=1 << 16)
        self.fh.write(",".join(COLUMNS) + ",true_inductance_uH\n")

    def __call__(self, r: Reading) -> None:
        def f(v, fmt):
            return "" if v != v else fmt % v

        self.fh.write(f"{r.t_s:.4f},{f(r.inductance_uh, '%.6f')},{f(r.pressure_mpa, '%.5f')},"
                      f"{f(r.force_n, '%.5f')},{f(r.length_mm, '%.4f')},{r.true_force_n:.5f},"
                      f"{r.true_length_mm:.4f},{r.true_pressure_mpa:.5f},{r.true_inductance_uh:.6f}\n")

    def close(self) -> None:
        self.fh.close()


def main_rig(config: str, speed: float | None = None, duration_s: float | None = None,
             truth_dir: str | None = None, stats: bool = False) -> int:
    """``ptca sim rig``: open a pty per rig, print ``ID PATH`` lines, pace until told to stop."""
    cfg = load_config(config)
    speed = cfg.speed if speed is None else speed
    if not speed > 0:
        raise PtcaError("--speed must be > 0")
    benches = cfg.benches()
    writers = []
    if truth_dir is not None:
        d = Path(truth_dir)
        d.mkdir(parents=True, exist_ok=True)
        for b in benches:
            for r in b.rigs:
                w = _TruthWriter(d / f"{r.cfg.id}.csv")
                r.on_reading.append(w)
                writers.append(w)
    for b in benches:
        for r in b.rigs:
            path = r.open_pty()
            print(f"{r.cfg.id} {path}", flush=True)
    pacer = Pacer(benches, speed)
    stop_sig = {"n": 0}

    def on_signal(signum, frame):
        stop_sig["n"] += 1
        pacer._stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        pacer.run(duration_s)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for w in writers:
            w.close()
        for b in benches:
            b.close()
    if stats:
        s = pacer.stats.summary()
        print(f"sim rig: {s['steps']} steps, {s['misses']} deadline misses, lateness p50 "
              f"{s['p50_ms']:.3f} ms p99 {s['p99_ms']:.3f} ms max {s['max_ms']:.3f} ms",
              file=sys.stderr, flush=True)
    return 0
