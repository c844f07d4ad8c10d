"""Table I force-tracking rows through the real processes: ``ptca sim rig`` + ``ptca actuator`` + Zenoh.

For each trajectory (sine / triangle at 0.2 and 0.05 Hz; ``--quick``: sine 0.2 Hz only) one
``ptca sim rig`` process runs three isometric rigs with the in-process run's rig settings and seed,
one per strategy (open loop, sensor feedback, self-sensing), at ``--speed`` × real time, streaming the
truth with ``--truth-dir``.  One ``ptca actuator`` process per rig loads the parameter file written
from this run's calibration and records every sample.  This process joins them on a Zenoh session of
its own (loopback, multicast off, a free port; the actuators connect to it with a per-run JSON5
file), and commands each actuator like an operator would: SETPOINT (FORCE, the strategy's feedback,
the reference offset), then — once the actuator's published rig time says the lead-in is over — one
TRAJECTORY command (shape, frequency, amplitude, offset).  Every wait polls with a deadline.

Scoring: the true force of the truth CSV against the setpoint column of the actuator's recording,
joined on rig time (sample index), from one period after the trajectory started to its end.

The actuator process uses its own controller gains (``ControllerConfig.matched``: the paper's gains
rescaled in FORCE mode), not the paper's per-tick gains the in-process Table I rows use, so each
process row is paired with an *in-process replay*: the same rig (config, seed) stepped in-process with
the node's observer, controller configuration and tick schedule, fed the recorded setpoint at the
recorded rig times.  What differs between a row and its replay is the path: serial framing, pacing
against wall time, the command's latency from the actuator process to the rig.
"""

from __future__ import annotations

import csv
import math
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from actuator.child import Child, ChildExited

__all__ = ["run_process_row", "run_process_rows", "replay", "DEFAULT_SPEED"]

#: Time scale of ``ptca sim rig`` for these runs (docs/sim.md ``--speed``).
DEFAULT_SPEED = 1.0
ROBOT = "reproduce"
#: actuator/rig id per strategy (wire names: one key chunk)
IDS = {"Open-Loop": "ol", "Sensor FB": "sensor", "Self-Sensing": "self"}
PUBLISH_EVERY = 5  # states are only used for scheduling here; the recording has every sample


class _Proc(Child):
    """A ``ptca`` child of the process rows, its output written to ``log``."""

    def __init__(self, argv: list[str], log: Path) -> None:
        super().__init__(argv, env=dict(os.environ, PYTHONUNBUFFERED="1"), log=log, log_mode="w")

    def wait_line(self, pattern: str, timeout: float) -> re.Match:
        try:
            return self.next_match(pattern, timeout)
        except ChildExited:
            raise RuntimeError(f"{' '.join(self.argv[2:4])} exited ({self.p.wait()}) before printing "
                               f"{pattern!r}: {' | '.join(self.lines[-5:])}") from None
        except TimeoutError:
            raise RuntimeError(f"{' '.join(self.argv[2:4])}: no line {pattern!r} within {timeout:g} s") from None

    def stop(self, timeout: float = 15.0) -> int | None:
        return super().stop(timeout)


def _ptca(*args: str) -> list[str]:
    return [sys.executable, "-P", "-m", "ptca", *args]  # -P: the cwd cannot shadow ptca's packages


def _free_port() -> int:
    import socket

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        return so.getsockname()[1]


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    """A CSV with a header line; empty cells are NaN."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], [r for r in rows[1:] if r and len(r) == len(rows[0])]
    cols = {}
    for j, name in enumerate(header):
        cols[name] = np.array([float(r[j]) if r[j] != "" else math.nan for r in body])
    return cols


# ------------------------------------------------------------------------------------ the replay
def replay(params, rig_cfg, feedback: str, rec: dict[str, np.ndarray], *, control_rate_hz: float = 20.0,
           pressure_limit_mpa: float = 0.65) -> dict[str, np.ndarray]:
    """Step ``rig_cfg`` in-process the way the actuator process ran it (see the module docstring).

    ``rec``: the actuator's recording (``t_s``, ``setpoint``, ``mode``).  The rig idles (vented) until
    the first recorded sample (the actuator's handshake: its observer starts there), the node's tick
    schedule runs from there, the controller (the node's configuration) from the first sample in FORCE
    mode, with the recorded setpoint.  Returns per-sample ``t_s``, ``true_force_n``, ``force_est_n``,
    ``command_mpa`` from the first recorded sample on.
    """
    from actuator.control import Controller, ControllerConfig, ControlMode
    from actuator.control import Feedback as Fb
    from actuator.observer import HybridObserver
    from sim.plant import RigPlant

    rate = float(rig_cfg.sample_rate_hz)
    idx = np.rint(rec["t_s"] * rate).astype(np.int64)
    plant = RigPlant(rig_cfg)
    while int(round(plant.step().t_s * rate)) < idx[0] - 1:
        pass  # vented, nobody listening (the rig runs from its boot; the actuator connects later)
    obs = HybridObserver(params, sample_rate_hz=rate)
    cc = ControllerConfig.matched(ControlMode.FORCE, params.dynamic, rate_hz=control_rate_hz,
                                  pressure_max_mpa=pressure_limit_mpa, feedback=Fb(feedback))
    controller = None
    period = 1.0 / control_rate_hz
    next_tick = None
    u = 0.0
    sp_by_idx = dict(zip(idx.tolist(), rec["setpoint"].tolist(), strict=True))
    n = int(idx[-1] - idx[0] + 1)
    out = {k: np.full(n, math.nan) for k in ("t_s", "true_force_n", "force_est_n", "command_mpa", "setpoint")}
    sp = math.nan
    for i in range(n):
        r = plant.step()
        t = r.t_s
        est = obs.step(r.inductance_uh, r.pressure_mpa, t)
        sp = sp_by_idx.get(int(idx[0]) + i, sp)  # a lost frame: hold the last setpoint
        # the node's own tick schedule (actuator.node.ActuatorNode._tick_due)
        due = False
        if next_tick is None or t < next_tick - period or t >= next_tick + period:
            next_tick, due = t + period, True
        elif t >= next_tick:
            next_tick, due = next_tick + period, True
        if due and math.isfinite(sp):
            if controller is None:
                controller = Controller(cc)
            fb = cc.feedback
            measured = (est.force_n if fb is Fb.SELF_SENSING else r.force_n if fb is Fb.SENSOR else math.nan)
            load = r.force_n if math.isfinite(r.force_n) else None
            u = min(max(controller.update(t, sp, measured, length_mm=r.length_mm, load_n=load), 0.0),
                    pressure_limit_mpa)
        plant.set_pressure(u)
        out["t_s"][i] = t
        out["true_force_n"][i] = r.true_force_n
        out["force_est_n"][i] = est.force_n
        out["command_mpa"][i] = u
        out["setpoint"][i] = sp
    return out


# ------------------------------------------------------------------------------- the process run
def _batch(s, params_file: Path, params, work: Path, j: int, label: str, shape: str, freq: float,
           methods, session, speed: float, progress, done_frac: float, frac_width: float) -> list[dict]:
    """One trajectory, every strategy in parallel: one rig process, one actuator process per strategy."""
    import json

    import zenoh

    from actuator import wire
    from actuator.wire import CommandKind, Health, Keys, Mode, ReplyCode
    from sim.plant import RigConfig

    seed = s.seed + 100 + j  # the in-process rows' seed for this trajectory
    per = 1.0 / freq
    periods = s.periods_fast if freq >= 0.1 else s.periods_slow
    run_s = periods * per
    d = work / f"traj{j}"
    d.mkdir()
    rig_cfgs = {m: RigConfig(id=IDS[m], fixture="isometric", x0_mm=s.x0_mm, length_mm=s.force_length_mm,
                             sample_rate_hz=s.ctl_rate_hz, seed=seed, loadcell=True, laser=False)
                for m, _fb in methods}
    cfg_file = d / "rigs.json"
    cfg_file.write_text(json.dumps({"rigs": [
        {"id": c.id, "fixture": c.fixture, "x0_mm": c.x0_mm, "length_mm": c.length_mm,
         "sample_rate_hz": c.sample_rate_hz, "seed": c.seed, "loadcell": True, "laser": False}
        for c in rig_cfgs.values()]}, indent=1))
    keys = Keys(ROBOT)
    procs: list[_Proc] = []
    subs = []
    phases: dict[str, float] = {}
    w0 = time.monotonic()
    try:
        rig = _Proc(_ptca("sim", "rig", str(cfg_file), "--truth-dir", str(d), "--speed", f"{speed:g}", "--stats"),
                    d / "rig.log")
        procs.append(rig)
        ports = {}
        for _ in methods:
            m = rig.wait_line(r"^(\w+) (/\S+)$", 60)
            ports[m.group(1)] = m.group(2)
        acts = {}
        for mname, _fb in methods:
            aid = IDS[mname]
            acts[mname] = _Proc(_ptca("actuator", "--port", ports[aid], "--id", aid, "--params", str(params_file),
                                      "--robot", ROBOT, "--zenoh-config", str(work / "zenoh-actuator.json5"),
                                      "--record", str(d / f"{aid}.rec.csv"), "--command-timeout", "0",
                                      "--publish-every", str(PUBLISH_EVERY)), d / f"{aid}.log")
            procs.append(acts[mname])
        state_subs = {m: session.declare_subscriber(keys.state(IDS[m]), zenoh.handlers.RingChannel(64))
                      for m, _ in methods}
        reply_subs = {m: session.declare_subscriber(keys.reply(IDS[m]), zenoh.handlers.FifoChannel(256))
                      for m, _ in methods}
        pubs = {m: session.declare_publisher(keys.cmd(IDS[m])) for m, _ in methods}
        subs += [*state_subs.values(), *reply_subs.values(), *pubs.values()]
        last: dict[str, wire.ActuatorState | None] = {m: None for m, _ in methods}
        replies: dict[str, list] = {m: [] for m, _ in methods}

        def drain() -> None:
            for m, sub in state_subs.items():
                while (smp := sub.try_recv()) is not None:
                    last[m] = wire.decode(smp.payload.to_bytes())
                while (smp := reply_subs[m].try_recv()) is not None:
                    replies[m].append(wire.decode(smp.payload.to_bytes()))
            for p in procs:
                if p.p.poll() is not None:
                    raise RuntimeError(f"{' '.join(p.argv[3:5])} exited ({p.p.returncode}): "
                                       + " | ".join(p.lines[-5:]))

        def wait_for(pred, timeout: float, what: str) -> None:
            deadline = time.monotonic() + timeout
            while True:
                drain()
                if pred():
                    return
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{what}: not within {timeout:g} s")
                time.sleep(0.01)  # a poll period, not a synchronisation

        seqs = {"n": 0}

        def send(m: str, **kw) -> int:
            seqs["n"] += 1
            pubs[m].put(wire.encode(wire.ActuatorCommand(cmd_seq=seqs["n"], sender="ptca-reproduce", **kw)))
            return seqs["n"]

        def ok_reply(m: str, seq: int) -> bool:
            for rp in replies[m]:
                if rp.cmd_seq == seq:
                    if rp.code != ReplyCode.OK:
                        raise RuntimeError(f"actuator {IDS[m]} refused command {seq}: {rp.message}")
                    return True
            return False

        phases["rig_ready"] = time.monotonic() - w0
        wait_for(lambda: all(st is not None and not st.health & Health.RIG_DISCONNECTED for st in last.values()),
                 90, "every actuator connected to its rig")
        phases["connected"] = time.monotonic() - w0
        fbs = dict(methods)
        sent = {m: send(m, kind=CommandKind.SETPOINT, mode=Mode.FORCE, feedback=_wire_fb(fb),
                        setpoint=s.force_offset_n) for m, fb in methods}
        wait_for(lambda: all(ok_reply(m, q) for m, q in sent.items()), 30, "SETPOINT replies")
        phases["setpoint_ok"] = time.monotonic() - w0
        t_mode: dict[str, float] = {}
        t_traj: dict[str, float] = {}
        wall0 = time.monotonic()
        limit = 60 + 3 * (s.lead_in_s + run_s) / speed  # bounded: 3× the nominal wall time

        def step() -> bool:
            for m in fbs:
                st = last[m]
                if st is None:
                    continue
                if m not in t_mode and st.mode == Mode.FORCE:
                    t_mode[m] = st.t_rig_s
                if m in t_mode and m not in t_traj and st.t_rig_s >= t_mode[m] + s.lead_in_s:
                    q = send(m, kind=CommandKind.TRAJECTORY, mode=Mode.FORCE, feedback=_wire_fb(fbs[m]),
                             setpoint=s.force_offset_n, shape=_wire_shape(shape), frequency_hz=freq,
                             amplitude=s.force_amplitude_n)
                    t_traj[m] = st.t_rig_s
                    sent[m] = q
            if t_traj:
                el = min(last[m].t_rig_s - t_traj.get(m, last[m].t_rig_s) for m in fbs) / run_s
                progress(done_frac + frac_width * min(max(el, 0.0), 1.0))
            return len(t_traj) == len(fbs) and all(last[m].t_rig_s >= t_traj[m] + run_s + 0.2 for m in fbs)

        wait_for(step, limit, f"{label}: the trajectories' {run_s:g} s of rig time")
        for m, q in sent.items():
            if not ok_reply(m, q):
                raise RuntimeError(f"actuator {IDS[m]}: no reply to the TRAJECTORY command")
        wall = time.monotonic() - wall0
        phases["done"] = time.monotonic() - w0
    finally:
        for obj in subs:
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 — closing anyway
                pass
        for p in reversed(procs):  # actuators first (they vent), then the rig (closes the truth files)
            p.stop()
            phases["stopped " + (p.argv[3] if p is rig else p.argv[p.argv.index("--id") + 1])] = time.monotonic() - w0
    stats = next((ln for ln in rig.lines if ln.startswith("sim rig:")), "")
    mm = re.search(r"(\d+) steps, (\d+) deadline misses", stats)
    rig_steps, rig_misses = (int(mm.group(1)), int(mm.group(2))) if mm else (0, -1)
    rows = []
    for mname, fb in methods:
        aid = IDS[mname]
        rec = _read_csv(d / f"{aid}.rec.csv")
        truth = _read_csv(d / f"{aid}.csv")
        rows.append(_score(s, params, rig_cfgs[mname], fb, rec, truth, label, shape, freq, mname, per, run_s)
                    | {"speed": speed, "wall_s": wall, "phases_wall_s": phases, "rig_steps": rig_steps,
                       "rig_deadline_misses": rig_misses})
    return rows


def _score(s, params, rig_cfg, fb, rec, truth, label, shape, freq, mname, per, run_s) -> dict:
    from sim.reproduce.experiments import metrics

    rate = float(rig_cfg.sample_rate_hz)
    ri = np.rint(rec["t_s"] * rate).astype(np.int64)
    ti = np.rint(truth["t_s"] * rate).astype(np.int64)
    pos = {int(k): n for n, k in enumerate(ti.tolist())}
    have = np.array([int(k) in pos for k in ri.tolist()])
    true_f = np.array([truth["true_force_N"][pos[int(k)]] if int(k) in pos else math.nan for k in ri.tolist()])
    sp = rec["setpoint"]
    # Trajectory start: the node starts the trajectory's clock at the last sample before the command
    # (its rig time then), so the first sample whose setpoint leaves the offset is one period later.
    moving = np.flatnonzero(np.isfinite(sp) & (np.abs(sp - s.force_offset_n) > 1e-9))
    if moving.size == 0:
        raise RuntimeError(f"{mname}: the recording never follows the trajectory")
    t0 = float(rec["t_s"][moving[0]]) - 1.0 / rate
    t = rec["t_s"]
    win = (t >= t0 + per) & (t <= t0 + run_s)
    m = metrics(true_f[win], sp[win])
    m["estimate"] = metrics(rec["force_est_N"][win], true_f[win])
    rp = replay(params, rig_cfg, fb.value, rec)
    rw = (rp["t_s"] >= t0 + per - 1e-9) & (rp["t_s"] <= t0 + run_s + 1e-9)
    mr = metrics(rp["true_force_n"][rw], rp["setpoint"][rw])
    mr["estimate"] = metrics(rp["force_est_n"][rw], rp["true_force_n"][rw])
    seq = rec["rig_seq"]
    return {"quantity": "force", "trajectory": label, "shape": shape, "frequency_hz": freq, "method": mname,
            "feedback": fb.value, "path": "process path", "metrics": m, "replay": mr,
            "samples": int(t.size), "scored": int(np.sum(win)),
            "lost_before": int(np.nansum(rec["lost_before"])),
            "samples_lost": int(np.sum(np.maximum(np.diff(ri) - 1, 0))),
            "seq_gaps": int(np.sum(np.diff(seq) != 1)),
            "truth_missing": int(np.sum(~have)),
            "t_traj_s": t0, "t_first_s": float(t[0]),
            "trace": {"t_s": t[win], "setpoint": sp[win], "true_force_n": true_f[win],
                      "replay_true_force_n": np.interp(t[win], rp["t_s"], rp["true_force_n"])}}


def _wire_fb(fb):
    from actuator.control import Feedback as Fb
    from actuator.wire import Feedback

    return {Fb.OPEN_LOOP: Feedback.OPEN_LOOP, Fb.SENSOR: Feedback.SENSOR, Fb.SELF_SENSING: Feedback.SELF_SENSING}[fb]


def _wire_shape(shape: str):
    from actuator.wire import TrajectoryShape

    return {"sine": TrajectoryShape.SINE, "triangle": TrajectoryShape.TRIANGLE}[shape]


def run_process_rows(s, params, table1: dict, out, progress, *, speed: float = DEFAULT_SPEED,
                     keep_dir: Path | None = None) -> dict:
    """Every Table I force row (``s.quick``: sine 0.2 Hz, one row per strategy) through the processes.

    Returns ``{"ok": True, "note": …, "rows": [...], "speed": …}``, or ``{"ok": False, "note": why}``
    when a process could not be started or did not answer in time (the report says so)."""
    import zenoh

    from actuator.session import loopback_config
    from sim.reproduce.experiments import FORCE_TRAJECTORIES, METHODS

    trajs = FORCE_TRAJECTORIES[:1] if s.quick else FORCE_TRAJECTORIES
    work = Path(tempfile.mkdtemp(prefix="ptca-reproduce-"))
    t_start = time.perf_counter()
    try:
        params_file = work / "params.json"
        params.save(params_file)
        port = _free_port()
        (work / "zenoh-actuator.json5").write_text(
            '{\n  mode: "peer",\n  scouting: { multicast: { enabled: false }, gossip: { enabled: true } },\n'
            '  listen: { endpoints: ["tcp/127.0.0.1:0"] },\n'
            f'  connect: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},\n}}\n')
        weights = [s.lead_in_s + (s.periods_fast if f >= 0.1 else s.periods_slow) / f for _l, _s, f in trajs]
        total = sum(weights)
        rows = []
        with zenoh.open(loopback_config(listen=[f"tcp/127.0.0.1:{port}"])) as session:
            done = 0.0
            for j, (label, shape, freq) in enumerate(trajs):
                rows += _batch(s, params_file, params, work, j, label, shape, freq, METHODS, session, speed,
                               progress, done / total, weights[j] / total)
                done += weights[j]
                progress(done / total)
    except (RuntimeError, OSError) as exc:
        return {"ok": False, "note": f"the process run failed: {exc}"}
    finally:
        if keep_dir is not None:
            shutil.copytree(work, keep_dir, dirs_exist_ok=True)
        shutil.rmtree(work, ignore_errors=True)
    elapsed = time.perf_counter() - t_start
    lost = sum(r["samples_lost"] for r in rows)
    note = (f"{len(rows)} force-tracking rows ({len(trajs)} trajector{'y' if len(trajs) == 1 else 'ies'} × "
            f"{len(METHODS)} strategies, one `ptca sim rig` with three rigs and three `ptca actuator` processes "
            f"per trajectory) at --speed {speed:g}, {elapsed:.0f} s of wall time; {lost} samples lost.")
    return {"ok": True, "note": note, "rows": rows, "speed": speed, "elapsed_s": elapsed}


def run_process_row(s, params, table1: dict, out, progress, **kw) -> dict:
    """Compatibility name for :func:`run_process_rows`."""
    return run_process_rows(s, params, table1, out, progress, **kw)
