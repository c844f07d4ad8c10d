"""Multi-host deployment in network namespaces: one router host, one actuator host, one operator host.

The test creates three namespaces (``ptca-t-<pid>-r``, ``-a``, ``-o``) joined by two veth pairs:
router↔actuator on 10.213.1.0/30 and router↔operator on 10.213.2.0/30, with no forwarding, so the
actuator and operator hosts can reach the router and nothing else — every message has to cross the
router.  Configs are generated from deploy/router.json5, deploy/actuator-host.json5 and
deploy/operator-host.json5 exactly as a user would edit them (the LAN placeholder 192.168.1.10
replaced with the router's address on each link, the credentials file path filled in).

``ptca sim rig`` does not exist in the tree yet, so the actuator host runs wire-level stand-ins
(test_deploy_tools.py: a process publishing ``ptca/t/act/a1/state`` as user ``actuator`` and one
subscribed to ``ptca/t/act/a1/cmd``), and the operator host a commander stand-in publishing commands
as user ``operator`` plus a state subscriber.  The router is the real ``ptca router``.

Namespaces are always removed in the fixture's teardown.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from tests.test_deploy_tools import REPO, client_sets, got_payloads, router, tool

pytestmark = pytest.mark.netns

DEPLOY = REPO / "deploy"
PLACEHOLDER = "192.168.1.10"
NET_A = ("10.213.1.1", "10.213.1.2")  # router side, actuator side (/30)
NET_O = ("10.213.2.1", "10.213.2.2")  # router side, operator side (/30)
PORT = 7447  # inside the test's own namespaces: nothing else listens there


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


@pytest.fixture
def hosts():
    """Three namespaces {"r", "a", "o"} wired router↔actuator and router↔operator; removed afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("needs the 'ip' command (iproute2)")
    if os.geteuid() != 0:
        pytest.skip("needs root to create network namespaces")
    base = f"ptca-t-{os.getpid()}"
    ns = {k: f"{base}-{k}" for k in ("r", "a", "o")}
    made: list[str] = []
    try:
        for name in ns.values():
            r = _ip("netns", "add", name, check=False)
            if r.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {r.stderr.strip()}")
            made.append(name)
            _ip("-n", name, "link", "set", "lo", "up")
        tag = str(os.getpid() % 100000)
        for side, (r_addr, h_addr) in (("a", NET_A), ("o", NET_O)):
            r_if, h_if = f"p{tag}r{side}", f"p{tag}{side}"  # ≤ 15 characters
            _ip("link", "add", r_if, "netns", ns["r"], "type", "veth",
                "peer", "name", h_if, "netns", ns[side])
            _ip("-n", ns["r"], "addr", "add", f"{r_addr}/30", "dev", r_if)
            _ip("-n", ns[side], "addr", "add", f"{h_addr}/30", "dev", h_if)
            _ip("-n", ns["r"], "link", "set", r_if, "up")
            _ip("-n", ns[side], "link", "set", h_if, "up")
        yield ns
    finally:
        for name in made:
            _ip("netns", "del", name, check=False)
        left = _ip("netns", "list", check=False).stdout
        assert not any(name in left for name in made), f"namespaces left behind: {left}"


def _edit(src: Path, dst: Path, replace: dict[str, str]) -> Path:
    """Copy a deploy/ example, replacing its placeholders (each must be present)."""
    text = src.read_text()
    for old, new in replace.items():
        assert old in text, f"{src.name}: {old!r} not found"
        text = text.replace(old, new)
    dst.write_text(text)
    return dst


def test_router_actuator_operator_hosts_in_namespaces(hosts: dict[str, str], tmp_path: Path):
    ns = hosts
    creds = shutil.copy(DEPLOY / "credentials.example.txt", tmp_path / "credentials.txt")
    router_conf = _edit(DEPLOY / "router.json5", tmp_path / "router.json5", {
        f'"tcp/{PLACEHOLDER}:7447", "tcp/127.0.0.1:7447"':
            f'"tcp/{NET_A[0]}:{PORT}", "tcp/{NET_O[0]}:{PORT}", "tcp/127.0.0.1:{PORT}"',
        '"deploy/credentials.txt"': json.dumps(str(creds)),
    })
    act_conf = _edit(DEPLOY / "actuator-host.json5", tmp_path / "actuator-host.json5",
                     {PLACEHOLDER: NET_A[0], "timeout_ms: -1": "timeout_ms: 10000"})
    ops_conf = _edit(DEPLOY / "operator-host.json5", tmp_path / "operator-host.json5",
                     {PLACEHOLDER: NET_O[0], "timeout_ms: -1": "timeout_ms: 10000"})

    # The operator host has no route to the actuator host: only the router connects them.
    assert _ip("-n", ns["o"], "route", "get", NET_A[1], check=False).returncode != 0

    def on(host: str) -> list[str]:
        return ["ip", "netns", "exec", ns[host]]

    state, cmd = "ptca/t/act/a1/state", "ptca/t/act/a1/cmd"
    procs = []
    try:
        t0 = time.monotonic()
        r = router(router_conf, prefix=on("r"))
        procs.append(r)
        r.wait_line(lambda line: line == "ptca router: ready", 20)
        for addr in (NET_A[0], NET_O[0]):
            assert f"ptca router: listening on tcp/{addr}:{PORT}" in r.lines, r.lines
        act_cmd = tool("sub", act_conf, cmd, name="actuator-cmd-sub", prefix=on("a"))
        ops_state = tool("sub", ops_conf, state, name="operator-state-sub", prefix=on("o"))
        procs += [act_cmd, ops_state]
        act_cmd.wait_line(lambda line: line == "ready", 20)
        ops_state.wait_line(lambda line: line == "ready", 20)
        act_state = tool("pub", act_conf, state, tag="state", prefix=on("a"))
        ops_cmd = tool("pub", ops_conf, cmd, tag="cmd", prefix=on("o"))
        # A viewer on the operator host (authenticated, not allowed to command): filtered by the router.
        viewer_cmd = tool("pub", ops_conf, cmd, *client_sets(f"tcp/{NET_O[0]}:{PORT}", user="viewer",
                                                             password="change-me-viewer"), tag="viewer",
                          prefix=on("o"))
        procs += [act_state, ops_cmd, viewer_cmd]

        ops_state.wait_line(lambda line: line.startswith("got ") and " state " in line, 20)
        act_cmd.wait_line(lambda line: line.startswith("got ") and " cmd " in line, 20)
        elapsed = time.monotonic() - t0
        t20 = int(viewer_cmd.wait_line(lambda line: line.startswith("sent 20 "), 20).split()[2])
        deadline = time.monotonic() + 10
        while not any(t > t20 + 200_000_000 for _, t in got_payloads(act_cmd, cmd, "cmd")):
            assert time.monotonic() < deadline, act_cmd.lines[-5:]
            time.sleep(0.02)
        assert got_payloads(act_cmd, cmd, "viewer") == []

        # Both hosts' links arrive at the router from their own subnets.
        r.wait_line(lambda line: "link up" in line and f"tcp/{NET_A[1]}:" in line, 5)
        r.wait_line(lambda line: "link up" in line and f"tcp/{NET_O[1]}:" in line, 5)
        print(f"\nnetns: state actuator-host → router → operator-host and commands back both flow "
              f"({len(got_payloads(ops_state, state, 'state'))} states, "
              f"{len(got_payloads(act_cmd, cmd, 'cmd'))} commands); viewer's commands dropped; "
              f"{elapsed:.2f} s from router start to both directions flowing")
    finally:
        for p in reversed(procs):
            p.stop()
