"""Real processes on 127.0.0.1: `forksense safety` with `person_release: manual`, `forksense vehicle-sim`,
and `forksense can reset` as the operator's button, over ZenohBus.

A box steps into the stop field (the labels are stale, so the geometric obstacle counts as a person):
PERSON_STOP, latched. The box goes and the truck stands still: the STOP stays beyond the hold. One
`forksense can reset` releases it; the truck drives again. Only states and their order are asserted.
"""

import signal
import subprocess
import sys
import time

import pytest
from guard_scenes import Scene, render
from helpers import endpoint, stop_all, wait_for
from test_safety_integration import CLEAR_YARD, REPO, Observer, start_safety_and_vehicle

from forksense.can import dbc

pytestmark = [pytest.mark.integration, pytest.mark.slow]
IN_THE_WAY = render(Scene(boxes=[(3.9, 4.1, -0.2, 0.2, 0.0, 1.8)]))  # 1.1 m ahead of the front face


def reasons(obs: Observer, since_s: float) -> list[tuple[dbc.SafetyState, dbc.Reason]]:
    return [(s, r) for t, s, r in obs.detail if t >= since_s]


class ResetObserver(Observer):
    """Observer that also keeps each command's reason bits."""

    def __init__(self, ports: list[int]) -> None:
        self.detail: list[tuple[float, dbc.SafetyState, dbc.Reason]] = []
        super().__init__(ports)

    def _on_frame(self, msg) -> None:
        super()._on_frame(msg)
        if msg.arbitration_id == self.codec.safety.frame_id:
            f = self.codec.decode_safety(bytes(msg.data))
            self.detail.append((msg.timestamp, f.state, f.reason))


def test_a_manual_person_stop_is_released_by_forksense_can_reset(tmp_path):
    _, safety, vehicle, s_port, v_port = start_safety_and_vehicle(
        tmp_path, "policy.release.person_release=manual"
    )
    obs = None
    try:
        obs = ResetObserver([s_port, v_port])
        obs.feeding.set()
        assert wait_for(lambda: obs.states and obs.states[-1][2] > 0.2, 60), "the truck never drove"
        CLEAR_YARD["front"] = IN_THE_WAY  # the Observer renders from this table
        t_in = time.time()
        assert wait_for(lambda: any(r & dbc.Reason.PERSON_STOP for _, r in reasons(obs, t_in)), 10)
        assert wait_for(lambda: obs.states[-1][2] < 0.01, 20), "the truck did not stop"
        CLEAR_YARD["front"] = render(Scene())
        time.sleep(2.0)  # four times the 500 ms hold, at standstill, nothing in the way
        t_clear = time.time()
        time.sleep(0.5)
        held = reasons(obs, t_clear)
        assert held and all(s is dbc.SafetyState.STOP and r & dbc.Reason.PERSON_STOP for s, r in held)
        t_reset = time.time()
        press = subprocess.run(
            [sys.executable, "-m", "services.cli", "can", "reset", "--connect", endpoint(s_port)],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert press.returncode == 0, press.stderr
        ok = wait_for(lambda: any(s is dbc.SafetyState.DRIVE for s, _ in reasons(obs, t_reset)), 10)
        log = (tmp_path / "safety.log").read_text()
        assert ok, f"no DRIVE after the reset: {log[-1500:]}"
        assert "operator reset: person STOP released to STOP" in log
        assert wait_for(lambda: obs.states[-1][2] > 0.2, 30), "the truck did not drive again"
    finally:
        CLEAR_YARD["front"] = render(Scene())
        if obs is not None:
            obs.close()
        stop_all((safety, vehicle), signal.SIGINT)
