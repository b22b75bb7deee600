"""node.runtime with real processes on 127.0.0.1: a router, a source and a relay service.

The source (tests/common/runtime_peer.py) publishes Frames through the runtime; the relay subscribes,
derives a Segmentation and publishes it. The test's own Zenoh session watches the output, the Health
stream and the liveliness tokens, injects malformed payloads, and kills/terminates the processes.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from helpers import endpoint, free_port, open_test_session, start_router, stop_all, wait_for

from forksense.contracts import codec, topics
from forksense.contracts.messages import Health, Segmentation

pytestmark = [pytest.mark.integration, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]
PEER = Path(__file__).with_name("runtime_peer.py")
VEHICLE = "fk1"


class Procs:
    """Processes of one test; every one is ended in `close` (always called from a finally block)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.procs = tmp, {}
        self.env = {**os.environ, "PYTHONPATH": str(REPO)}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        log = (self.tmp / f"{name}.log").open("w")
        self.procs[name] = subprocess.Popen(
            [sys.executable, *argv], cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT
        )
        return self.procs[name]

    def router(self, port: int) -> None:
        self.procs["router"] = start_router(port, self.tmp / "router.log")

    def peer(self, role: str, port: int, *sets: str) -> subprocess.Popen:
        argv = [
            str(PEER),
            role,
            "--zenoh-connect",
            endpoint(port),
            "--set",
            "zenoh.shm_enabled=false",
        ]
        for s in sets:
            argv += ["--set", s]
        return self.start(role, argv)

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text()

    def close(self) -> None:
        stop_all(self.procs.values(), signal.SIGKILL)


class Observer:
    """The test's own Zenoh session: keeps what arrives on the segmentation, Health and liveliness keys."""

    def __init__(self, port: int) -> None:
        self.session = open_test_session(connect=[port])
        self.lock = threading.Lock()
        self.segs: list[Segmentation] = []
        self.health: dict[str, list[tuple[float, Health]]] = {}
        self.alive: list[tuple[str, zenoh.SampleKind]] = []
        self._subs = [
            self.session.declare_subscriber(topics.stream("segmentation").wildcard(VEHICLE), self._on_seg),
            self.session.declare_subscriber(topics.stream("health").wildcard(VEHICLE), self._on_health),
            self.session.liveliness().declare_subscriber("fk/*/health/**", self._on_alive, history=True),
        ]

    def _on_seg(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.segs.append(codec.decode(Segmentation, sample.payload.to_bytes()))

    def _on_health(self, sample: zenoh.Sample) -> None:
        h = codec.decode(Health, sample.payload.to_bytes())
        with self.lock:
            self.health.setdefault(h.service, []).append((time.monotonic(), h))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.alive.append((str(sample.key_expr), sample.kind))

    def last_health(self, service: str, pred=lambda h: True) -> Health | None:
        with self.lock:
            hits = [h for _, h in self.health.get(service, []) if pred(h)]
        return hits[-1] if hits else None

    def saw(self, service: str, kind: zenoh.SampleKind) -> bool:
        key = topics.stream("health").format(vehicle=VEHICLE, service=service)
        with self.lock:
            return (key, kind) in self.alive

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runtime")
    port = free_port()
    procs, obs = Procs(tmp), None
    try:
        procs.router(port)
        obs = Observer(port)
        procs.peer("relay", port)
        procs.peer("source", port)
        assert wait_for(lambda: len(obs.segs) >= 5, 30), procs.log("relay") + procs.log("source")
        yield port, procs, obs
    finally:
        if obs is not None:
            obs.close()
        procs.close()


def test_delivery_through_source_and_relay(graph):
    _, _, obs = graph
    with obs.lock:
        segs = list(obs.segs)
    seqs = [s.header.seq for s in segs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    for seg in segs:
        labels = codec.from_tensor(seg.labels, dtype=np.uint8, shape=(2, 3, 4))
        n = labels.flat[0]  # the frame number the source put first in its ramp (mod 256)
        np.testing.assert_array_equal(labels.ravel(), (np.arange(24) + n) % 256)
        assert seg.sensor == "front" and seg.header.source == "relay_front"


def test_stage_stamps_appended_and_preserved(graph):
    _, _, obs = graph
    with obs.lock:
        seg = obs.segs[-1]
    h = seg.header
    assert [s.stage for s in h.stages] == ["source", "relay"]
    src, rel = h.stages
    assert h.stamp_ns == src.start_ns > 0, "derive_header keeps the capture stamp"
    assert src.start_ns <= src.end_ns <= rel.start_ns <= rel.end_ns <= h.publish_ns
    assert h.valid and h.frame_id == "vehicle"


def test_health_at_1_hz_with_input_stats(graph):
    _, _, obs = graph
    h = wait_for(lambda: obs.last_health("relay_front", lambda h: h.inputs and h.inputs[0].received > 10), 10)
    assert h is not None
    (inp,) = h.inputs
    assert inp.key == topics.stream("frame").format(vehicle=VEHICLE, sensor="front")
    assert inp.rate_hz > 0 and inp.latency_p50_ms >= 0 and inp.latency_p99_ms >= inp.latency_p50_ms
    assert inp.dropped >= 0 and inp.errors == h.counters.get("malformed:frame", 0)
    assert h.counters["relayed"] > 0 and h.stage_p50_ms >= 0 and h.rss_bytes > 0 and h.ok
    assert h.status == "running" and h.header.valid and h.header.source == "relay_front"
    (out,) = h.outputs
    assert out.key == topics.stream("segmentation").format(vehicle=VEHICLE, sensor="front")
    assert wait_for(lambda: len(obs.health.get("relay_front", [])) >= 4, 10)
    with obs.lock:
        t = [t for t, _ in obs.health["relay_front"]]
    period_s = statistics.median(np.diff(t))
    print(f"Health period of relay_front: {period_s * 1000:.0f} ms (median of {len(t) - 1})")
    assert 0.5 < period_s < 2.0  # 1 Hz, loosely: the machine is shared


def test_malformed_payload_is_counted_and_the_loop_goes_on(graph):
    _, _, obs = graph
    key = topics.stream("frame").format(vehicle=VEHICLE, sensor="front")

    def counted():
        obs.session.put(key, b"\xff" * 16)  # repeated: a new peer may miss its first put
        return obs.last_health("relay_front", lambda h: h.counters.get("malformed:frame", 0) > 0)

    h = wait_for(counted, 15, poll_s=0.2)
    assert h is not None, "the relay's Health never counted the malformed payload"
    assert h.inputs[0].errors == h.counters["malformed:frame"]
    with obs.lock:
        before = obs.segs[-1].header.seq
    assert wait_for(lambda: obs.segs[-1].header.seq > before + 3, 10), "the relay stopped after bad input"


def test_sigkill_loses_the_token_and_sigterm_shuts_down_cleanly(tmp_path, router):
    port = int(router.rsplit(":", 1)[1])
    procs, obs = Procs(tmp_path), None
    try:
        obs = Observer(port)
        relay = procs.peer("relay", port)
        source = procs.peer("source", port)
        assert wait_for(lambda: obs.saw("relay_front", zenoh.SampleKind.PUT), 30), procs.log("relay")
        assert wait_for(lambda: obs.saw("source_front", zenoh.SampleKind.PUT), 30), procs.log("source")
        assert wait_for(lambda: obs.segs, 30)

        source.send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        assert wait_for(lambda: obs.saw("source_front", zenoh.SampleKind.DELETE), 15)
        print(f"liveliness DELETE {(time.monotonic() - t0) * 1000:.0f} ms after SIGKILL")
        assert source.wait(timeout=5) == -signal.SIGKILL
        assert not obs.saw("relay_front", zenoh.SampleKind.DELETE)

        relay.send_signal(signal.SIGTERM)
        assert relay.wait(timeout=5) == 0, procs.log("relay")
        assert wait_for(lambda: obs.saw("relay_front", zenoh.SampleKind.DELETE), 5)
        assert "stopped (pid" in procs.log("relay") and "Traceback" not in procs.log("relay")
    finally:
        if obs is not None:
            obs.close()
        procs.close()
