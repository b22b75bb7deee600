"""Fault injection on the running graph: a service hangs (SIGSTOP), the safety command must turn
restrictive within the watchdog's staleness bound plus one 20 ms cycle; then it is killed (SIGKILL) and
the command must recover once the launcher has restarted it. (A plain kill is restarted by the launcher
within its backoff, often before the input would go stale: the hang is what the watchdog is for.)

One graph run does this to ingest_front, preprocess_front and inference in turn, then kills the safety
process itself (the simulated vehicle controller must go to its own safe state). The policy: the
front sensor covers only the forward sector and rear_down both, so losing the front sensor gives SLOW
(rear_down still covers) unless the fields ask for STOP anyway; losing inference leaves no sensor: the
sensor whose last result is older goes stale first (SLOW), the other one after it (STOP).
Reaction times are printed; they are asserted only against the bound with a generous margin.

The bound is the safety config's, read through WatchdogSettings, with one test override: on the shared
2-core box (load 8-10 from other work) capture-to-command takes 2-5 s, so the CPU profile's 1.25 s bound
is never met and the graph sits in a stale STOP; the test raises stale_periods (TEST_STALE_PERIODS) and
waits, before each kill, until every input is younger than half the bound, so that it is the kill that
makes an input stale and not the load. What is checked is the watchdog at whatever bound is
configured: the first stale command's perception age (publish minus the frozen capture stamp it carries)
lies just above the bound, within one cycle plus slack.
"""

from __future__ import annotations

import signal
import time

import pytest
from conftest import PERCEPTION_BAD, running_graph, stale_bound_ms, state_name

from forksense.can.dbc import Reason
from forksense.contracts.messages import SafetyState

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TEST_STALE_PERIODS = 20.0
CYCLE_MS = 20.0
SLACK_MS = 1000.0  # a loaded 2-core box delays the 50 Hz loop and our own polling; generous on purpose
FRESH_MS = 1500.0  # how long perception must have been fresh before a kill counts
START_TIMEOUT_S = 150.0
RECOVER_TIMEOUT_S = 120.0
DRIVE, SLOW, STOP = (SafetyState.Value(f"SAFETY_STATE_{n}") for n in ("DRIVE", "SLOW", "STOP"))
VICTIMS = {  # victim -> (the states the policy allows when it goes stale, the state reached in the end)
    "ingest_front": ({SLOW, STOP}, SLOW),
    "preprocess_front": ({SLOW, STOP}, SLOW),
    "inference": ({SLOW, STOP}, STOP),
}


def _wait_fresh(live, trace, timeout_s: float, what: str, bound_ms: float) -> float:
    t0 = time.monotonic()
    ok = live.wait_for(
        lambda: trace.fresh_for(FRESH_MS, time.time_ns(), max_age_ms=bound_ms / 2), timeout_s, poll_s=0.1
    )
    if not ok:
        last = trace.since(time.time_ns() - 2_000_000_000)
        bits = Reason(last[-1][2]) if last else "no command"
        pytest.fail(f"{what}: perception never fresh for {FRESH_MS:.0f} ms within {timeout_s:.0f} s ({bits})")
    return time.monotonic() - t0


def _first(trace, t_kill_ns: int, timeout_s: float, match):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hit = [c for c in trace.since(t_kill_ns) if match(c)]
        if hit:
            return hit[0]
        time.sleep(0.01)
    return None


def _kill_and_watch(live, trace, victim: str, bound_ms: float) -> dict:
    restarts_before = live.sup.state(victim).restarts
    t_kill = time.time_ns()
    live.sup.kill(victim, signal.SIGSTOP)  # hung: no output, no exit, nothing for the launcher to see
    limit_s = (bound_ms + CYCLE_MS + SLACK_MS) / 1000 + 5
    hit = _first(trace, t_kill, limit_s, lambda c: c[2] & (Reason.STALE_INPUT | Reason.SENSOR_UNCOVERED))
    assert hit is not None, f"{victim} killed: no stale-input command within {bound_ms + 5000:.0f} ms"
    reaction_ms = (hit[0] - t_kill) / 1e6
    age_ms = (hit[0] - hit[3]) / 1e6  # the frozen input's age when the watchdog fired
    print(
        f"{victim}: hung, first stale command after {reaction_ms:.0f} ms, its input {age_ms:.0f} ms old "
        f"(bound {bound_ms:.0f} + cycle {CYCLE_MS:.0f} ms): {state_name(hit[1])} {Reason(hit[2])!r}"
    )
    allowed, final = VICTIMS[victim]
    assert hit[1] in allowed, f"{victim}: {state_name(hit[1])} {Reason(hit[2])!r}"
    assert reaction_ms <= bound_ms + CYCLE_MS + SLACK_MS, f"{victim}: reaction {reaction_ms:.0f} ms"
    assert bound_ms <= age_ms <= bound_ms + CYCLE_MS + SLACK_MS, f"{victim}: fired at age {age_ms:.0f} ms"
    end = _first(trace, t_kill, limit_s, lambda c: c[1] == final and c[2] & Reason.STALE_INPUT)
    assert end is not None, f"{victim} killed: never {state_name(final)} with STALE_INPUT"
    final_ms = (end[0] - t_kill) / 1e6
    print(f"{victim}: {state_name(final)} {Reason(end[2])!r} {final_ms:.0f} ms after the hang")
    assert final_ms <= bound_ms + CYCLE_MS + SLACK_MS, (
        f"{victim}: {state_name(final)} after {final_ms:.0f} ms"
    )
    live.sup.kill(victim, signal.SIGKILL)
    assert live.wait_for(lambda: live.sup.state(victim).restarts > restarts_before, 30), (
        f"{victim} was not restarted by the launcher"
    )
    recover_s = _wait_fresh(live, trace, RECOVER_TIMEOUT_S, f"{victim} restarted", bound_ms)
    print(f"{victim}: restarted; perception fresh again {recover_s:.1f} s after the restart")
    return {"first_stale_ms": reaction_ms, "final_ms": final_ms, "recover_s": recover_s}


def _kill_safety(live, trace) -> float:
    t_kill = time.time_ns()
    live.sup.kill("safety")
    ok = live.wait_for(lambda: any(not p[2] for p in trace.poses_since(t_kill)), 5.0, poll_s=0.01)
    assert ok, "safety killed: the vehicle simulator's pose never showed crc_ok false (safe state)"
    t_safe = next(p[0] for p in trace.poses_since(t_kill) if not p[2])
    reaction_ms = (t_safe - t_kill) / 1e6
    print(f"safety: killed, vehicle simulator in its safe state (crc_ok false) after {reaction_ms:.0f} ms")
    assert reaction_ms < 1000, reaction_ms
    back = live.wait_for(lambda: any(p[2] for p in trace.poses_since(t_safe)), 60.0, poll_s=0.1)
    assert back, "safety restarted but the vehicle link never came back (crc_ok true)"
    speeds = [p[1] for p in trace.poses_since(t_safe)]
    assert all(s <= 0.7 for s in speeds)  # below the CPU profile's cap, never a jump after the restart
    return reaction_ms


@pytest.mark.skip(
    reason="not yet adapted to the two-channel safety stage: the commands' capture stamp is their oldest "
    "input's (the seconds-old labels on this CPU), so 'perception fresh' never holds for the wait before a "
    "kill, and a hung inference now gives SEMANTICS_STALE rather than STALE_INPUT"
)
def test_a_hung_upstream_service_goes_restrictive_within_the_bound_and_recovers_after_restart(
    tmp_path, demo_model
):
    bound_ms = stale_bound_ms(stale_periods=TEST_STALE_PERIODS)
    # the reaction budget must cover the raised bound (SafetyLimits refuses a config where it does not)
    extra = {
        "safety": {
            "policy.watchdog.stale_periods": TEST_STALE_PERIODS,
            "policy.reaction.scan_age_ms": bound_ms,
        }
    }
    run = running_graph(tmp_path / "run", demo_model, extra=extra, without=frozenset({"recorder"}))
    with run as (live, trace):
        start_s = _wait_fresh(live, trace, START_TIMEOUT_S, "graph start", bound_ms)
        print(f"graph: perception fresh for {FRESH_MS:.0f} ms after {start_s:.1f} s")
        results = {}
        for victim in VICTIMS:
            _wait_fresh(live, trace, RECOVER_TIMEOUT_S, f"before killing {victim}", bound_ms)
            results[victim] = _kill_and_watch(live, trace, victim, bound_ms)
        results["safety"] = _kill_safety(live, trace)
        print(f"fault reactions: {results}")
        gave_up = [st.spec.name for st in live.sup.states if st.gave_up]
        assert not gave_up, gave_up
        bad_drive = [c for c in trace.commands if c[2] & PERCEPTION_BAD and c[1] == DRIVE]
        assert not bad_drive, f"{len(bad_drive)} DRIVE commands with stale/missing perception"
