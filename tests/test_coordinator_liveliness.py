"""The coordinator holds the robot when an actuator process dies, and resumes when it returns.

One stand-in process per actuator (so that one can be killed with SIGKILL), a real
``ptca coordinator`` process, and the test's own Zenoh session as the hub; all on 127.0.0.1.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from robot.description import load_robot
from robot.statics import RobotModel
from tests.proc_util import Proc, poll
from tests.test_coordinator import IDS, ROBOT_FILE, TIP_TOL_M, Watcher, coordinator, fake, setpoints
from tests.zenoh_util import hub_and_spoke

#: A lost actuator must show in the coordinator's status (and its shapes) within this long.
HOLD_DEADLINE_S = 0.200


def _commands(proc: Proc, start: int) -> list[str]:
    return [ln.split()[2] for ln in proc.lines[start:] if ln.startswith("CMD") and ln.endswith("coordinator")]


def _kill_and_measure(w: Watcher, proc: Proc, act: str) -> None:
    """SIGKILL ``proc``; the status and a shape must show the robot held within HOLD_DEADLINE_S."""
    n_shapes = len(w.shapes)
    t_kill = time.monotonic()
    proc.signal(signal.SIGKILL)
    t_status, st = w.wait_status(lambda s: s["held"] and act in s["missing"], 2, f"held, {act} missing")
    assert st["missing"] == [act] and act not in st["alive"]
    t_shape = poll(lambda: next((t for t, s in w.shapes[n_shapes:] if s.held), None), 2, 0.002, "held shape")
    proc.p.wait(5)
    d_status, d_shape = t_status - t_kill, t_shape - t_kill
    print(f"{act} killed: status held after {d_status * 1e3:.1f} ms, held shape after {d_shape * 1e3:.1f} ms")
    assert d_status <= HOLD_DEADLINE_S and d_shape <= HOLD_DEADLINE_S, (d_status, d_shape)


def _hold_window(procs: dict[str, Proc], seconds: float) -> dict[str, list[str]]:
    """Commands each live stand-in receives from the coordinator during ``seconds`` (an observation
    window, not a synchronisation)."""
    marks = {a: len(p.lines) for a, p in procs.items()}
    t_end = time.monotonic() + seconds
    poll(lambda: time.monotonic() > t_end, seconds + 2)
    return {a: _commands(p, marks[a]) for a, p in procs.items()}


def test_missing_actuator_holds_robot_and_return_resumes(tmp_path):
    model = RobotModel(load_robot(ROBOT_FILE))
    hub, spokes = hub_and_spoke(tmp_path, 6)
    robot = "tlive"
    w = Watcher(hub, robot)
    acts = {a: fake([a], robot, spokes[i]) for i, a in enumerate(IDS)}
    coord = coordinator(robot, spokes[3])
    started = list(acts.values())
    try:
        w.wait_status(lambda s: not s["held"] and s["alive"] == list(IDS), 20, "all alive")
        poll(lambda: w.shapes and not w.shapes[-1][1].held, 5, what="a shape, not held")

        # A target: one setpoint at each actuator.
        t1 = model.forward([1.8, 0.2, 0.9], gravity=True).tip_position_m
        w.target(t1, 1)
        _, st = w.wait_status(lambda s: s["target_seq"] == 1 and s["reachable"] is not None, 10, "solved")
        assert st["reachable"]
        poll(lambda: all(setpoints(acts[a]) for a in IDS), 5, what="setpoints at a1..a3")
        old = {a: setpoints(acts[a])[-1][1] for a in IDS}

        # SIGKILL a2: held within the deadline, the others keep their setpoints (keepalives only).
        _kill_and_measure(w, acts["a2"], "a2")
        seen = _hold_window({a: acts[a] for a in ("a1", "a3")}, 1.1)
        for a, kinds in seen.items():
            assert "SETPOINT" not in kinds and kinds.count("KEEPALIVE") >= 1, (a, kinds)
        st = w.status()
        assert st["held"] and {a: st["tendon_forces_n"][a] for a in IDS} == pytest.approx(old, abs=1e-4)

        # a2 returns: no longer held; it is given its setpoint again.
        acts["a2"] = fake(["a2"], robot, spokes[4])
        started.append(acts["a2"])
        w.wait_status(lambda s: not s["held"] and s["missing"] == [], 10, "resumed")
        got = poll(lambda: setpoints(acts["a2"]), 5, what="a2's setpoint re-sent")
        assert got[0][1] == pytest.approx(old["a2"], abs=1e-4)

        # SIGKILL a3, then a new target while held: queued, no new setpoint anywhere.
        _kill_and_measure(w, acts["a3"], "a3")
        t2 = model.forward([0.3, 1.5, 0.2], gravity=True).tip_position_m
        w.target(t2, 2)
        w.wait_status(lambda s: s["target_seq"] == 2 and s["target_pending"] and s["held"], 5, "queued")
        seen = _hold_window({a: acts[a] for a in ("a1", "a2")}, 1.1)
        for a, kinds in seen.items():
            assert "SETPOINT" not in kinds, (a, kinds)

        # a3 returns: the queued target is solved and commanded to every actuator.
        marks = {a: len(acts[a].lines) for a in ("a1", "a2")}
        acts["a3"] = fake(["a3"], robot, spokes[5])
        started.append(acts["a3"])
        _, st = w.wait_status(lambda s: not s["held"] and s["target_seq"] == 2 and not s["target_pending"],
                              10, "queued target commanded")
        assert st["reachable"]
        new = {a: st["tendon_forces_n"][a] for a in IDS}

        def arrived():
            last = {a: (setpoints(acts[a], marks.get(a, 0)) or [(a, None)])[-1][1] for a in IDS}
            return all(v is not None and abs(v - new[a]) < 1e-4 for a, v in last.items())

        poll(arrived, 5, what="the new setpoints at a1..a3")
        tip = model.forward([new[a] for a in IDS], gravity=True).tip_position_m
        assert np.linalg.norm(tip - t2) < TIP_TOL_M
    finally:
        coord.stop()
        for p in started:
            p.stop()
        w.close()
