"""node.runtime without other processes: headers, meters, command line, one local session."""

import time

import numpy as np
import pytest
from helpers import zenoh_settings

from forksense.config import ServiceSettings
from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header, Health, SafetyCommand, StageStamp
from node import runtime
from node.runtime import Service, StreamMeter, derive_header, stamp


def test_derive_header_keeps_capture_stamp_stages_and_validity():
    parent = Header(stamp_ns=123, publish_ns=9, seq=7, source="ingest_front", frame_id="os", valid=True)
    parent.stages.append(StageStamp(stage="ingest", start_ns=1, end_ns=2))
    h = derive_header(parent, frame_id="vehicle")
    assert (h.stamp_ns, h.frame_id, h.valid, [s.stage for s in h.stages]) == (
        123,
        "vehicle",
        True,
        ["ingest"],
    )
    assert (h.seq, h.source, h.publish_ns) == (0, "", 0), "publisher fields are the new publisher's"
    stamp(h, "preprocess", 5, 6)
    assert [s.stage for s in parent.stages] == ["ingest"], "the parent is not modified"


@pytest.mark.parametrize(
    ("parent_valid", "valid", "expected"), [(True, True, True), (False, True, False), (True, False, False)]
)
def test_derive_header_validity_is_anded(parent_valid, valid, expected):
    assert derive_header(Header(valid=parent_valid), "f", valid=valid).valid is expected


def test_derive_header_without_parent_and_stamp_override():
    assert derive_header(None, "f").stamp_ns == 0 and derive_header(None, "f", valid=False).valid is False
    assert derive_header(Header(stamp_ns=5, valid=True), "f", stamp_ns=9).stamp_ns == 9


def test_stamp_defaults_end_to_now():
    h = Header()
    before = time.time_ns()
    stamp(h, "x", 10)
    assert h.stages[0].stage == "x" and h.stages[0].start_ns == 10 and h.stages[0].end_ns >= before


def test_meter_counts_gaps_per_source_and_reports_stats():
    m = StreamMeter("k")
    t0 = 10**18
    for i, (src, seq) in enumerate([("a", 1), ("a", 2), ("b", 1), ("a", 5), ("b", 2), ("a", 4)]):
        m.message(
            Header(source=src, seq=seq, stamp_ns=t0 + i * 100_000_000 - 2_000_000), t0 + i * 100_000_000
        )
    m.error()
    st = m.stats(t0 + 5 * 100_000_000 + 50_000_000)
    assert (st.received, st.dropped, st.errors) == (6, 2, 1)  # a: 3 and 4 missing at 5; 4 late is no gain
    assert st.rate_hz == pytest.approx(10.0) and st.age_ms == pytest.approx(50.0)
    assert st.latency_p50_ms == pytest.approx(2.0) and st.latency_p99_ms == pytest.approx(2.0)


def test_meter_without_messages():
    st = StreamMeter("k").stats(1)
    assert (st.rate_hz, st.age_ms, st.latency_p50_ms, st.received) == (0.0, -1.0, -1.0, 0)


def test_meter_rate_uses_the_last_5_s_only():
    m = StreamMeter("k")
    for i in range(10):
        m.message(None, i * 1_000_000_000)  # 1 Hz for 10 s
    assert m.stats(10 * 1_000_000_000).rate_hz == pytest.approx(1.0)
    assert m.received == 10


def test_command_line_overrides():
    args = runtime._parse_args(
        "x", ["--set", "a.b=[1, 2]", "--set", "s=text", "--zenoh-connect", "tcp/127.0.0.1:1"]
    )
    assert runtime.overrides_from(args) == {"a.b": [1, 2], "s": "text", "zenoh.connect": ["tcp/127.0.0.1:1"]}


def test_run_service_with_a_bad_config_exits_2_with_one_line(tmp_path, capsys):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("vehicle: fk1\nnope: 1\n")
    called = []
    rc = runtime.run_service("x", ServiceSettings, lambda svc, c: called.append(1), ["--config", str(cfg)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not called and err == f"forksense x: {cfg}: nope: unknown key"


def test_health_without_a_session_reports_counters_and_stage_times():
    svc = Service("svc", ServiceSettings(), instance="front")
    svc.count("malformed:scan", 2)
    with svc.stage() as st:
        pass
    assert st.end_ns >= st.start_ns > 0
    h = svc.health()
    assert h.service == "svc_front" and h.counters["malformed:scan"] == 2 and h.stage_p50_ms >= 0
    assert h.ok and h.header.valid and h.rss_bytes > 0
    svc.stop()
    assert not svc.health().ok and not svc.running and svc.wait(0)


@pytest.fixture
def local_service():
    """One service on a session that neither listens nor connects: it delivers to itself only."""
    svc = Service("local", ServiceSettings(zenoh=zenoh_settings()))
    svc.open()
    try:
        yield svc
    finally:
        svc.close()


def frame(n: int) -> Frame:
    f = Frame(header=Header(stamp_ns=time.time_ns(), valid=True), sensor="front")
    codec.to_tensor(np.full(3, n, np.uint8), out=f.input)
    return f


def recv_until(sub, pub, make, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s  # local delivery may miss puts right after declaring
    while time.monotonic() < deadline:
        pub() if pub else None
        got = sub.recv(timeout_s=0.05)
        if got is not None and make(got):
            return got
    return None


def test_local_publish_subscribe_and_malformed_is_counted(local_service):
    svc = local_service
    sub, pub = svc.subscriber("frame", sensor="front"), svc.publisher("frame", sensor="front")
    got = recv_until(sub, lambda: pub.put(frame(1)), lambda m: True)
    assert got is not None and got.header.source == "local" and got.header.seq >= 1
    assert codec.from_tensor(got.input).tolist() == [1, 1, 1]
    for _ in range(3):
        svc.session.put(pub.key, b"\xff\xff\xff")
    pub.put(frame(2))
    assert recv_until(sub, None, lambda m: codec.from_tensor(m.input)[0] == 2) is not None
    assert svc.counters["malformed:frame"] >= 1 and sub.meter.errors == svc.counters["malformed:frame"]
    assert svc.health().inputs[0].errors == sub.meter.errors


def test_publisher_refuses_the_wrong_message_type(local_service):
    pub = local_service.publisher("safety_command")
    with pytest.raises(TypeError, match="SafetyCommand"):
        pub.put(Health())
    pub.put(SafetyCommand())  # the right type goes out


def test_tap_decodes_by_key_and_reports_bad_payloads(local_service):
    svc = local_service
    errors = []
    tap = svc.tap("fk/fk1/**", on_error=lambda key, payload, exc: errors.append((key, payload)))
    key = svc.key("frame", sensor="front")
    assert recv_until(tap, lambda: svc.session.put(key, codec.encode(frame(3))), lambda m: True) is not None
    assert tap.last_key == key
    bad_key = "fk/fk1/not/a/stream"
    deadline = time.monotonic() + 5
    while not (errors and svc.counters["unknown_key:fk/fk1/**"]) and time.monotonic() < deadline:
        svc.session.put(key, b"\x0a\x05ab")
        svc.session.put(bad_key, codec.encode(frame(4)))
        tap.poll()
    assert errors and errors[0] == (key, b"\x0a\x05ab")
    assert svc.counters["malformed:fk/fk1/**"] >= 1 and svc.counters["unknown_key:fk/fk1/**"] >= 1


def test_tap_admit_false_leaves_payload_unread(local_service):
    """admit(key) is asked before the payload is copied or decoded: a refused sample never reaches the
    decoder (a malformed one is not even counted as malformed) nor the tap's meter."""
    svc = local_service
    asked, errors = [], []
    tap = svc.tap(
        "fk/fk1/lidar/**",
        on_error=lambda key, payload, exc: errors.append(key),
        admit=lambda key: asked.append(key) or key.endswith("/front/frame"),
    )
    refused, wanted = svc.key("frame", sensor="rear_down"), svc.key("frame", sensor="front")

    def put() -> None:
        svc.session.put(refused, b"\x0a\x05ab")  # malformed: would be counted if it were decoded
        svc.session.put(refused, codec.encode(frame(5)))
        svc.session.put(wanted, codec.encode(frame(6)))

    got = recv_until(tap, put, lambda m: True)
    assert got is not None and codec.from_tensor(got.input)[0] == 6 and tap.last_key == wanted
    assert refused in asked and wanted in asked
    assert errors == [] and svc.counters["malformed:fk/fk1/lidar/**"] == 0
    assert tap.meter.errors == 0


def test_taps_sharing_a_wake_event_set_it_on_arrival(local_service):
    import threading

    svc = local_service
    wake = threading.Event()
    taps = [svc.tap(f"fk/fk1/lidar/{s}/frame", wake=wake) for s in ("front", "rear_down")]
    key = svc.key("frame", sensor="rear_down")
    deadline = time.monotonic() + 5
    while not wake.is_set() and time.monotonic() < deadline:
        svc.session.put(key, codec.encode(frame(7)))
        wake.wait(0.05)
    assert wake.is_set()
    assert taps[0].poll() is None and taps[1].recv(timeout_s=1.0) is not None


def test_a_service_logs_its_heap_when_asked(caplog):
    """heap.report_every_s > 0 (a soak's probe): glibc's account of the heap in the service's log."""
    settings = ServiceSettings(zenoh=zenoh_settings(), health_period_ms=50, heap={"report_every_s": 0.1})
    quiet = Service("quiet", ServiceSettings(zenoh=zenoh_settings(), health_period_ms=50))
    with caplog.at_level("INFO", logger="forksense"):
        for svc in (Service("probed", settings), quiet):
            svc.open()
            try:
                time.sleep(1.0)
            finally:
                svc.close()
    lines = [r.getMessage() for r in caplog.records if r.getMessage().startswith("heap: ")]
    assert 2 <= len(lines) <= 11, lines  # every 0.1 s for 1 s, from one of the two services only


def test_a_starved_subscriber_holds_a_bounded_number_of_samples(local_service):
    """A consumer that cannot take samples for a while (a process starved of CPU): Zenoh's ring channel
    drops the oldest, so at most depth + 1 more reach the subscriber's ring afterwards, the newest
    among them. (A zenoh-python callback would have queued all 40 and delivered them late.)"""
    from collections import deque

    class Counting(deque):
        appended = 0

        def append(self, x):
            Counting.appended += 1
            super().append(x)

    svc = local_service
    depth = 2
    sub = svc.subscriber("frame", depth=depth, sensor="front")
    pub = svc.publisher("frame", sensor="front")
    assert recv_until(sub, lambda: pub.put(frame(0)), lambda m: True) is not None
    time.sleep(0.2)
    while sub.poll() is not None:
        pass
    ring = sub._ring
    ring._q = Counting(maxlen=depth)
    with ring._cv:  # the feeder blocks on this lock, as a starved thread would not run
        for n in range(1, 41):
            pub.put(frame(n))
        time.sleep(0.5)  # every put has been delivered to the subscriber by now
    time.sleep(0.5)
    assert 1 <= Counting.appended <= depth + 1, Counting.appended
    got = [codec.from_tensor(m.input)[0] for m in iter(sub.poll, None)]
    assert got and got[-1] == 40 and len(got) <= depth


def test_a_feeder_counts_a_failed_receive_and_goes_on():
    import zenoh

    from node.runtime import _Ring

    class Handler:  # a ring channel's handler: one failure, one sample, then closed
        def __init__(self):
            self.script = [RuntimeError("transient"), "sample", zenoh.ZError("closed")]

        def recv(self):
            item = self.script.pop(0)
            if isinstance(item, Exception):
                raise item
            return item

    ring, errors = _Ring(4), []
    ring.feed_from(Handler(), "test", lambda: errors.append(1))
    ring.join(2.0)
    assert errors == [1] and ring.pop(0.0) == "sample" and ring.pop(0.0) is None


def test_meter_rate_follows_arrivals_not_a_burst_of_takes():
    """Two frames a second apart, taken together after a 2 s model run: 1 Hz, not 1000 Hz."""
    m = StreamMeter("k")
    t0 = 10**18
    m.message(None, t0 + 2_000_000_000, arrival_ns=t0)
    m.message(None, t0 + 2_001_000_000, arrival_ns=t0 + 1_000_000_000)
    assert m.stats(t0 + 2_001_000_000).rate_hz == pytest.approx(1.0)
