"""SerialTransport without a reader thread (the actuator's mode): recv reads the pty itself."""

from __future__ import annotations

import os
import threading
import time

import pytest

from actuator import protocol as p
from actuator.transport import Disconnected, RigClient, SerialTransport
from tests.test_transport import FakeRig, make_pty, next_of


@pytest.fixture
def pulled():
    master, slave, name = make_pty()
    fake = FakeRig(master, rate_hz=500.0)
    tr = SerialTransport(name, reader_thread=False)
    yield fake, tr
    tr.close()
    if not fake.stop_evt.is_set():
        fake.close()
    os.close(slave)


def test_pull_mode_handshake_batches_and_no_reader_thread(pulled):
    fake, tr = pulled
    before = {t.name for t in threading.enumerate()}
    client = RigClient(tr)
    info = client.connect()
    assert info.boot_id == fake.boot_id
    assert not any(n.startswith("ptca-rx") for n in {t.name for t in threading.enumerate()} - before)
    seq = client.set_pressure(0.2)
    got: list[p.Frame] = []
    while not any(isinstance(f, p.Ack) and f.acked_seq == seq for f in got):
        batch = client.recv_batch(1.0)
        assert batch, "nothing within 1 s"
        got += batch
    # the ACK may come before the next SAMPLE: read on (bounded) until one arrives after it
    deadline = time.monotonic() + 2.0
    while not any(isinstance(f, p.Sample) for f in got[[i for i, f in enumerate(got) if isinstance(f, p.Ack)][-1]:]):
        assert time.monotonic() < deadline, "no SAMPLE within 2 s of the ACK"
        got += client.recv_batch(1.0)
    samples = [f for f in got if isinstance(f, p.Sample)]
    assert samples and all(s.status & p.SampleStatus.HOST_SEEN for s in samples[-1:])
    assert tr.stats.decoder.frames_lost == 0
    client.close()


def test_pull_mode_recv_zero_timeout_reads_the_port(pulled):
    fake, tr = pulled
    tr.open()
    next_of(tr, p.Sample)  # blocking recv pulls
    n = tr.stats.frames_rx
    for _ in range(200_000):  # recv(0.0) alone (no blocking wait) must still read what arrived
        if tr.recv(0.0) is not None and tr.stats.frames_rx > n + 3:
            break
    assert tr.stats.frames_rx > n + 3


def test_pull_mode_detects_the_other_end_closing(pulled):
    fake, tr = pulled
    client = RigClient(tr)
    client.connect()
    fake.close()  # the pty master closes: the host side reads EIO / EOF
    with pytest.raises(Disconnected):
        for _ in range(10_000):
            client.recv_batch(0.5)
    assert tr.stats.disconnects == 1 and not tr.connected


def test_pull_batch_returns_what_arrived_and_queues_beyond_max_frames_in_order():
    # recv_batch of a pulling transport reads the port straight into the returned list; what is
    # beyond max_frames waits in the queue and comes next, in order, none lost.
    master, slave, name = make_pty()
    tr = SerialTransport(name, reader_thread=False)
    try:
        tr.open()
        enc = p.FrameEncoder()
        os.write(master, b"".join(enc.encode(p.Sample(t_us=i)) for i in range(7)))
        got: list[p.Frame] = []
        deadline = time.monotonic() + 5.0
        while len(got) < 7:
            assert time.monotonic() < deadline, f"only {len(got)} of 7 frames within 5 s"
            batch = tr.recv_batch(0.5, max_frames=3)
            assert len(batch) <= 3
            got += batch
        assert [f.t_us for f in got] == list(range(7))
        assert tr.stats.frames_rx == 7 and tr.stats.queue_drops == 0
        assert tr.recv_batch(0.0) == []  # nothing more: an empty batch, not an error
        os.close(master)  # the rig's end goes away: Disconnected once nothing is left
        with pytest.raises(Disconnected):
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                tr.recv_batch(0.1)
    finally:
        tr.close()
        os.close(slave)
