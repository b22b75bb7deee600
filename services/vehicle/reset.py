"""`forksense can reset`: an operator's reset button press, sent as the truck controller sends it.

CAN out: OperatorReset (proto/forksense.dbc) on the project's Zenoh CAN bus (or any python-can bus the
settings name), as vehicle_controller, one frame every 20 ms with alive counters in sequence: IDLE frames
with Request = NONE (the E2E sync phase of the safety stage's receiver, then the idle state a press
starts from), PRESS frames with Request = RESET (a 100 ms press), and one NONE frame that ends it. The
safety stage makes one reset request of the NONE -> RESET edge; a link silence in the middle of it
makes none (the safe outcome: run it again). Every frame goes through the send allowlist.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from forksense.can import allowlist, dbc, e2e
from node.can.interface import GuardedSender
from node.can.log import FrameLog

IDLE = 4  # NONE frames first: the 3-frame E2E sync phase, one more in case a frame is lost
PRESS = 5  # RESET frames
PERIOD_S = 0.02  # the message's GenMsgCycleTime
SETTLE_S = 0.5  # wait after opening the Zenoh bus: the router knows its publisher before the first frame


def press_frames(codec: dbc.CanCodec, first_counter: int = 0) -> list[bytes]:
    """The payloads of one press: IDLE x NONE, PRESS x RESET, NONE; alive counters in sequence."""
    frames, counter = [], first_counter
    none, reset = dbc.ResetRequest.NONE, dbc.ResetRequest.RESET
    for request in [none] * IDLE + [reset] * PRESS + [none]:
        frames.append(codec.encode_reset(dbc.ResetFrame(request, counter)))
        counter = e2e.next_counter(counter)
    return frames


def send_press(
    bus: can.BusABC,
    codec: dbc.CanCodec,
    frame_log: FrameLog,
    period_s: float = PERIOD_S,
    sleep: Callable[[float], None] = time.sleep,
) -> int:
    """Send one press on `bus` at the message's cycle time; returns the number of frames sent."""
    sender = GuardedSender(bus, allowlist.send_allowlist(codec.db, dbc.VEHICLE_NODE), frame_log)
    frames = press_frames(codec)
    next_t = time.monotonic()
    for data in frames:
        sender.send(
            can.Message(arbitration_id=codec.reset.frame_id, is_extended_id=False, data=data), time.time()
        )
        next_t += period_s
        sleep(max(0.0, next_t - time.monotonic()))
    return len(frames)
