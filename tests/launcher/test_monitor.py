"""The demo's reduction of what it saw (summary.json) and its verdict: pure, no Zenoh."""

from __future__ import annotations

from forksense.contracts.counters import INFO
from forksense.contracts.messages import Health, SafetyCommand, StageStamp, StreamStats
from services.inference.counters import COUNTERS as INFERENCE
from services.launcher.demo import can_frame_times, can_period_ms, count_can_frames, judge
from services.launcher.monitor import Observed, losses, percentiles, reasons, summarise
from services.preprocess.counters import COUNTERS as PREPROCESS
from services.recorder.counters import COUNTERS as RECORDER

NAMES = {1: "NO_INPUT", 2: "STALE_INPUT", 1024: "PERSON_STOP"}


def _cmd(state: int, reason: int, stamp_ns: int, publish_ns: int, stages=()) -> SafetyCommand:
    c = SafetyCommand(state=state, reason_bits=reason)
    c.header.stamp_ns, c.header.publish_ns = stamp_ns, publish_ns
    c.header.stages.extend(StageStamp(stage=s, start_ns=a, end_ns=b) for s, a, b in stages)
    return c


def test_state_changes_become_events_and_latency_is_counted_once_per_perception_result():
    obs = Observed(t0_ns=0)
    stages = [("ingest", 10_000_000, 20_000_000), ("safety", 90_000_000, 100_000_000)]
    obs.command(_cmd(3, 1, 0, 1_000_000_000), NAMES)
    obs.command(_cmd(3, 1, 0, 1_020_000_000), NAMES)
    obs.command(_cmd(1, 0, 5_000_000, 2_000_000_000, stages), NAMES)
    obs.command(_cmd(1, 0, 5_000_000, 2_020_000_000, stages), NAMES)  # same perception result again
    obs.command(_cmd(3, 1024 | 2, 6_000_000, 3_500_000_000), NAMES)
    assert [e["state"] for e in obs.events] == ["STOP", "DRIVE", "STOP"]
    assert obs.events[0] == {"t_s": 1.0, "state": "STOP", "reason": "NO_INPUT"}
    assert obs.events[2]["reason"] == "STALE_INPUT|PERSON_STOP"
    assert obs.end_to_end_ms == [95.0]
    assert obs.stage_ms["ingest"] == [10.0] and obs.commands == 5


def test_a_command_without_a_perception_parent_is_no_latency_sample():
    obs = Observed(t0_ns=0)
    own_only = [("safety", 1_000_000_000, 1_000_020_000)]  # stamped at decide time: no perception yet
    obs.command(_cmd(3, 1, 1_000_000_000, 1_000_030_000, own_only), NAMES)
    assert obs.end_to_end_ms == [] and not obs.stage_ms


def test_reasons_and_percentiles():
    assert reasons(0, NAMES) == "none"
    assert percentiles([]) == {"p50": None, "p99": None, "n": 0}
    assert percentiles([1.0, 2.0, 3.0])["p50"] == 2.0


def _health(service: str, outputs=(), inputs=(), counters=None, status="running", table=None) -> Health:
    """A Health as the runtime sends it: each counter with its kind from the service's table."""
    h = Health(service=service, outputs=list(outputs), inputs=list(inputs), status=status)
    for k, v in (counters or {}).items():
        h.counters[k] = v
        h.counter_kinds[k] = (table or INFERENCE).kind(k)
    return h


def test_summary_counts_frames_and_drops_from_health_and_ignores_the_launchers_own_session():
    obs = Observed()
    obs.health["ingest_front"] = _health(
        "ingest_front", [StreamStats(key="fk/fk1/lidar/front/scan", received=42)]
    )
    obs.health["inference"] = _health(
        "inference",
        [
            StreamStats(key="fk/fk1/perception/front/segmentation", received=7),
            StreamStats(key="fk/fk1/perception/rear_down/segmentation", received=6),
        ],
        [StreamStats(key="fk/fk1/lidar/front/frame", dropped=3, errors=1)],
        {"skip_invalid:rear_down": 2, "pair:batches": 9, "skip_spec_mismatch:front": 1},
    )
    obs.health["launcher"] = _health(
        "launcher", inputs=[StreamStats(key="fk/fk1/sim/vehicle/pose", dropped=99)]
    )
    s = summarise(obs, ["front", "rear_down"], can_frames_sent=10, model="m.onnx")
    assert s["frames_in"] == {"front": 42, "rear_down": 0}
    assert s["frames_segmented"] == 13
    assert s["drops"] == {
        "frame": 4,
        "inference:skip_spec_mismatch:front": 1,
        "inference:skip_invalid:rear_down": 2,
    }
    assert s["can_frames_sent"] == 10 and s["model"] == "m.onnx"
    assert sorted(s["services"]) == ["inference", "ingest_front"]  # not the launcher's own session


def test_can_frames_are_counted_from_a_candump_log(tmp_path):
    log = tmp_path / "can.log"
    log.write_text(
        "(1.000000) vcan0 100#0011223344556677\n(1.020000) vcan0 200#00\n(1.040000) vcan0 100#00\n"
    )
    assert count_can_frames(log, 0x100) == 2
    assert count_can_frames(tmp_path / "missing.log", 0x100) == 0


def test_the_can_period_is_measured_on_the_frames_sent(tmp_path):
    log = tmp_path / "can.log"
    lines = [f"({1 + 0.02 * i:.6f}) vcan0 100#00 T" for i in range(50)]
    lines += ["(2.500000) vcan0 100#00 T", "(2.510000) vcan0 100#00 R", "(2.505000) vcan0 200#00 T"]
    log.write_text("\n".join(lines) + "\n")
    times = can_frame_times(log, 0x100)
    assert len(times) == 51  # a received frame with the same id is not one of ours
    got = can_period_ms(times)
    assert got["p50"] == 20.0 and got["n"] == 50
    assert got["max"] == round((2.5 - 1.98) * 1e3, 2)  # the one gap the sender left
    assert can_period_ms([1.0])["p99"] is None


def test_judge_names_what_went_wrong(tmp_path):
    summary = {
        "frames_in": {"front": 3, "rear_down": 0},
        "frames_segmented": 0,
        "can_frames_sent": 0,
        "processes": {"safety": {"gave_up": True}},
    }
    problems = judge(summary, tmp_path)
    assert "no scans from sensor rear_down" in problems
    assert "no frame was segmented" in problems
    assert "no SafetyCommand frame in can.log" in problems
    assert "no recording.rrd written" in problems
    assert "process safety died and was not restarted" in problems
    (tmp_path / "recording.rrd").write_bytes(b"x")
    summary = {
        "frames_in": {"front": 3},
        "frames_segmented": 2,
        "can_frames_sent": 5,
        "processes": {"safety": {"gave_up": False}},
    }
    assert judge(summary, tmp_path) == []


def test_the_status_line_says_when_there_has_been_no_perception_yet():
    from services.launcher.view import safety_line

    obs = Observed(t0_ns=0)
    assert "no SafetyCommand yet" in safety_line(obs).plain
    never = _cmd(3, 1, 0, 1_000_000_000)
    never.perception_age_ms = 1e9  # the safety stage's cap: no segmentation at all yet
    obs.command(never, NAMES)
    assert "perception age - (none yet)" in safety_line(obs).plain
    seen = _cmd(1, 0, 0, 2_000_000_000)
    seen.perception_age_ms = 812.4
    obs.command(seen, NAMES)
    line = safety_line(obs).plain
    assert "DRIVE" in line and "perception age 812 ms" in line


def test_after_stopping_the_monitor_waits_for_each_services_final_health():
    from services.launcher.monitor import Monitor

    mon = object.__new__(Monitor)  # its logic only: the Health arrives through a scripted poll
    mon.obs = Observed()
    arriving = [[], [_health("safety", status="stopped")], [], [_health("inference", status="stopped")]]
    mon.obs.health = {"safety": _health("safety"), "inference": _health("inference")}

    def poll():
        for h in arriving.pop(0) if arriving else []:
            mon.obs.health[h.service] = h

    mon.poll = poll
    assert mon.wait_stopped(["router_local", "safety", "inference"], timeout_s=5.0) is True
    assert not arriving  # it polled until the last one came
    mon.obs.health["safety"] = _health("safety")  # one that never sends its final Health
    assert mon.wait_stopped(["safety"], timeout_s=0.1) is False


def test_drops_are_read_from_the_declared_kind_not_the_name():
    """The recorder's shed and pause are losses; invalid (recorded all the same) is not; an undeclared
    counter is shown as a loss; a counter called 'drop_...' of kind info is not one."""
    obs = Observed()
    counters = {
        "shed:scan": 3,
        "sink_paused": 2,
        "invalid:frame": 5,
        "received:scan": 40,
        "sink:flush_errors": 1,
    }
    obs.health["recorder"] = _health("recorder", counters=counters, table=RECORDER)
    obs.health["preprocess_front"] = _health(
        "preprocess_front", counters={"drop_no_metadata": 1, "metadata_queries": 2}, table=PREPROCESS
    )
    weird = _health("odd", counters={"x": 1})
    weird.counters["drop_but_info"] = 4
    weird.counter_kinds["drop_but_info"] = INFO
    weird.counters["never_declared"] = 7  # no kind sent: unspecified
    obs.health["odd"] = weird
    drops = summarise(obs, [], 0, "m")["drops"]
    assert drops == {
        "recorder:shed:scan": 3,
        "recorder:sink_paused": 2,
        "recorder:sink:flush_errors": 1,
        "preprocess_front:drop_no_metadata": 1,
        "odd:x": 1,  # undeclared in the inference table this helper defaults to
        "odd:never_declared": 7,
    }
    kinds = summarise(obs, [], 0, "m")["services"]["recorder"]["counter_kinds"]
    assert kinds["shed:scan"] == "drop" and kinds["invalid:frame"] == "info"
    assert losses(obs.health["recorder"]) == {"shed:scan": 3, "sink_paused": 2, "sink:flush_errors": 1}
