"""Fault injection on the running demo graph, against the two-channel safety stage.

The geometric channel clears the path from each sensor's Frame (preprocess output, before the network);
the labels of inference only add restriction. So the faults differ by victim:
- ingest_front or preprocess_front hung (SIGSTOP): the front Frame goes stale, the forward sector has no
  cover (rear_down covers only reverse), and the commands go STOP with STALE_INPUT | SENSOR_UNCOVERED
  within the Frame stale bound plus one 20 ms cycle. ingest_front is then killed and restarted by the
  launcher, preprocess_front continued (SIGCONT); either way the commands recover.
- inference killed (SIGKILL): its liveliness token goes at once, and the commands go STOP with
  UPSTREAM_UNHEALTHY (the goal is <= 150 ms; the time is printed, and asserted only against the generous
  TOKEN_LIMIT_MS: no Health comes from a dead process, so only the token can set the bit). Restarted by
  the launcher, it recovers.
- inference hung (SIGSTOP): every command carries SEMANTICS_STALE (every geometric obstacle counts as a
  possible person; on this CPU the labels are older than the 300 ms semantic bound anyway), and once the
  router's lease drops the hung process's session its token goes: UPSTREAM_UNHEALTHY, STOP. Then killed
  and restarted, it recovers.
- safety killed: the simulated vehicle controller goes to its own safe state.

"Fresh" is read off what every command carries, its reason bits: no geometric-channel fault (NO_INPUT,
STALE_INPUT, INVALID_INPUT, SENSOR_UNCOVERED, SENSOR_BLIND) and no UPSTREAM_UNHEALTHY. (A command's
capture stamp is its oldest input's, the seconds-old labels on this CPU: it says nothing about the
geometric channel.) Before each fault the test waits until the commands have been fresh for FRESH_MS, so
that it is the fault that makes them restrictive and not the load. Over the whole run no command may be
DRIVE with a channel fault or UPSTREAM_UNHEALTHY.

Reaction times are printed; they are asserted only against the bound with a generous margin (a loaded
2-core box delays the 50 Hz loop and our own polling). The bound is the safety config's, read through
WatchdogSettings, with one test override: TEST_STALE_PERIODS raises the Frame bound so that a Frame
delayed by the load on a shared box does not make the graph stale before the fault.
"""

from __future__ import annotations

import os
import signal
import time

import pytest
from conftest import running_graph, safety_watchdog, stale_bound_ms, state_name

from forksense.can.dbc import Reason
from forksense.contracts.messages import SafetyState

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TEST_STALE_PERIODS = 10.0  # Frame bound max(10 x 400, 800) = 4000 ms instead of 800 ms
CYCLE_MS = 20.0
SLACK_MS = 1000.0  # a loaded 2-core box delays the 50 Hz loop and our own polling; generous on purpose
FRESH_MS = 1500.0  # how long the commands must have been fresh before a fault counts
HOLD_S = 2.0  # how long a hang is kept after the first restrictive command (every command checked)
TOKEN_LIMIT_MS = 3000.0  # a killed process's token: 1.1 s seen at load 16 (the router and safety at nice 10)
LEASE_LIMIT_S = 40.0  # a hung process's session is dropped after the Zenoh lease (10 s by default)
START_TIMEOUT_S = 300.0  # a shared, loaded 2-core box: the first Frames took 100-150 s at load 20-35
RECOVER_TIMEOUT_S = 180.0
DRIVE, SLOW, STOP = (SafetyState.Value(f"SAFETY_STATE_{n}") for n in ("DRIVE", "SLOW", "STOP"))
GEOMETRY_BAD = (
    Reason.NO_INPUT
    | Reason.STALE_INPUT
    | Reason.INVALID_INPUT
    | Reason.SENSOR_UNCOVERED
    | Reason.SENSOR_BLIND
)
NOT_FRESH = GEOMETRY_BAD | Reason.UPSTREAM_UNHEALTHY


def _fresh_for(trace, duration_ms: float) -> bool:
    recent = trace.since(time.time_ns() - int(duration_ms * 1e6))
    # the commands keep coming; their rate is not what this checks: a loaded shared box slowed the 50 Hz
    # loop to 5-9 Hz in some runs (its misses are DEADLINE_MISS frames, counted and logged by the service)
    return len(recent) >= duration_ms / 500 and not any(c[2] & NOT_FRESH for c in recent)


def _wait_fresh(live, trace, timeout_s: float, what: str) -> float:
    t0 = time.monotonic()
    if not live.wait_for(lambda: _fresh_for(trace, FRESH_MS), timeout_s, poll_s=0.1):
        last = trace.since(time.time_ns() - 10_000_000_000)
        bits = Reason(last[-1][2]) if last else "no command"
        share = {r.name: sum(bool(c[2] & r) for c in last) / max(1, len(last)) for r in NOT_FRESH}
        pytest.fail(
            f"{what}: commands never fresh for {FRESH_MS:.0f} ms within {timeout_s:.0f} s (last: {bits!r}; "
            f"share of the last 10 s with each bit: {share}; load {os.getloadavg()})"
        )
    return time.monotonic() - t0


def _first(trace, t_ns: int, timeout_s: float, match):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        hit = next((c for c in trace.since(t_ns) if match(c)), None)
        if hit is not None:
            return hit
        time.sleep(0.005)
    return None


def _restrictive(bits: Reason):
    return lambda c: c[1] >= STOP and c[2] & bits == bits


def _react(trace, victim: str, t_fault: int, bits: Reason, limit_s: float, what: str) -> float:
    hit = _first(trace, t_fault, limit_s, _restrictive(bits))
    assert hit is not None, f"{victim} {what}: no STOP with {bits!r} within {limit_s:.1f} s"
    reaction_ms = (hit[0] - t_fault) / 1e6
    before = [c for c in trace.since(t_fault) if c[0] < hit[0]]
    gap_ms = (hit[0] - before[-1][0]) / 1e6 if before else float("nan")
    print(
        f"{victim}: {what}, first STOP with {bits!r} after {reaction_ms:.0f} ms "
        f"({state_name(hit[1])} {Reason(hit[2])!r}; {len(before)} commands without it in between, the last "
        f"{gap_ms:.0f} ms before it; load {os.getloadavg()[0]:.1f})"
    )
    return reaction_ms


def _hold(trace, victim: str, since_ns: int, bits: Reason) -> None:
    """While the fault lasts every command stays restrictive and carries the fault's reason."""
    time.sleep(HOLD_S)
    during = trace.since(since_ns)
    bad = [c for c in during if c[1] < STOP or c[2] & bits != bits]
    assert not bad, f"{victim}: {len(bad)} of {len(during)} commands during the fault not STOP with {bits!r}"


def _recover(live, trace, victim: str, how: str) -> float:
    if how == "kill":
        before = live.sup.state(victim).restarts
        live.sup.kill(victim, signal.SIGKILL)
        ok = live.wait_for(lambda: live.sup.state(victim).restarts > before, 30)
        assert ok, f"{victim} was not restarted by the launcher"
    else:
        live.sup.kill(victim, signal.SIGCONT)
    recover_s = _wait_fresh(live, trace, RECOVER_TIMEOUT_S, f"{victim} after {how}")
    print(f"{victim}: {how}; commands fresh again after {recover_s:.1f} s")
    return recover_s


def _hang_geometry(live, trace, victim: str, bound_ms: float, how: str) -> dict:
    bits = Reason.STALE_INPUT | Reason.SENSOR_UNCOVERED
    t_hang = time.time_ns()
    live.sup.kill(victim, signal.SIGSTOP)  # hung: no output, no exit, nothing for the launcher to see
    limit_ms = bound_ms + CYCLE_MS + SLACK_MS
    reaction_ms = _react(trace, victim, t_hang, bits, limit_ms / 1000 + 5, "hung")
    assert reaction_ms <= limit_ms, f"{victim}: reaction {reaction_ms:.0f} ms > {limit_ms:.0f} ms"
    _hold(trace, victim, t_hang + int(reaction_ms * 1e6), bits)
    return {"restrictive_ms": reaction_ms, "recover_s": _recover(live, trace, victim, how)}


def _kill_inference(live, trace) -> dict:
    t_kill = time.time_ns()
    live.sup.kill("inference", signal.SIGKILL)  # its token goes with its session
    reaction_ms = _react(trace, "inference", t_kill, Reason.UPSTREAM_UNHEALTHY, 10.0, "killed")
    # the goal is 150 ms; nothing else than the token makes this bit (no Health comes from a dead process)
    assert reaction_ms <= TOKEN_LIMIT_MS, f"inference killed: reaction {reaction_ms:.0f} ms"
    recover_s = _wait_fresh(live, trace, RECOVER_TIMEOUT_S, "inference after the kill")
    print(f"inference: restarted by the launcher; commands fresh again after {recover_s:.1f} s")
    return {"restrictive_ms": reaction_ms, "recover_s": recover_s}


def _hang_inference(live, trace, semantic_ms: float) -> dict:
    t_hang = time.time_ns()
    live.sup.kill("inference", signal.SIGSTOP)
    reaction_ms = _react(trace, "inference", t_hang, Reason.UPSTREAM_UNHEALTHY, LEASE_LIMIT_S, "hung")
    late = trace.since(t_hang + int((semantic_ms + CYCLE_MS + SLACK_MS) * 1e6))
    unlabelled = [c for c in late if not c[2] & Reason.SEMANTICS_STALE]
    assert not unlabelled, f"inference hung: {len(unlabelled)} commands without SEMANTICS_STALE"
    _hold(trace, "inference", t_hang + int(reaction_ms * 1e6), Reason.UPSTREAM_UNHEALTHY)
    return {"restrictive_ms": reaction_ms, "recover_s": _recover(live, trace, "inference", "kill")}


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
    assert all(s <= 1.2 for s in speeds)  # the CPU profile's 1.0 m/s cap, never a jump after the restart
    return reaction_ms


def test_a_hung_or_killed_upstream_service_goes_restrictive_and_recovers(tmp_path, demo_model):
    bound_ms = stale_bound_ms(stale_periods=TEST_STALE_PERIODS)
    semantic_ms = float(safety_watchdog()["semantic_stale_ms"])
    # the reaction budget must cover the raised bound (SafetyLimits refuses a config where it does not)
    extra = {
        "safety": {
            "policy.watchdog.stale_periods": TEST_STALE_PERIODS,
            "policy.reaction.scan_age_ms": bound_ms,
        }
    }
    run = running_graph(tmp_path / "run", demo_model, extra=extra, without=frozenset({"recorder"}))
    with run as (live, trace):
        start_s = _wait_fresh(live, trace, START_TIMEOUT_S, "graph start")
        print(
            f"graph: commands fresh for {FRESH_MS:.0f} ms after {start_s:.1f} s "
            f"(Frame bound {bound_ms:.0f} ms)"
        )
        steps = {
            "ingest_front hung, killed": lambda: _hang_geometry(
                live, trace, "ingest_front", bound_ms, "kill"
            ),
            "preprocess_front hung, continued": lambda: _hang_geometry(
                live, trace, "preprocess_front", bound_ms, "continue"
            ),
            "inference killed": lambda: _kill_inference(live, trace),
            "inference hung, killed": lambda: _hang_inference(live, trace, semantic_ms),
        }
        results = {}
        for name, step in steps.items():
            _wait_fresh(live, trace, RECOVER_TIMEOUT_S, f"before {name}")
            results[name] = step()
        results["safety killed: vehicle safe state ms"] = _kill_safety(live, trace)
        print(f"fault reactions (load {os.getloadavg()}): {results}")
        gave_up = [st.spec.name for st in live.sup.states if st.gave_up]
        assert not gave_up, gave_up
        bad_drive = [c for c in trace.commands if c[2] & NOT_FRESH and c[1] == DRIVE]
        assert not bad_drive, f"{len(bad_drive)} DRIVE commands with a channel fault or an unhealthy upstream"
