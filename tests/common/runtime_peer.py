"""Helper processes for tests/common/test_runtime_integration.py, built on node.runtime.

`python tests/common/runtime_peer.py source [service args]`: publishes a Frame (a small float32 ramp,
its first value the frame number) on the frame stream at `rate_hz`, stamping stage "source".
`python tests/common/runtime_peer.py relay [service args]`: turns each Frame into a Segmentation
(labels = the ramp as uint8) with derive_header, stamping stage "relay". Both are real run_service
processes: liveliness token, Health at `health_period_ms`, signals, session closed on exit.
"""

from __future__ import annotations

import sys

import numpy as np
from pydantic import Field

from forksense.config import ServiceSettings
from forksense.contracts import codec
from forksense.contracts.messages import Frame, Header, Segmentation
from node.runtime import Service, derive_header, run_service, stamp

RAMP_SHAPE = (2, 3, 4)


class PeerSettings(ServiceSettings):
    sensor: str = "front"
    rate_hz: float = Field(20.0, gt=0)


def source(svc: Service, cfg: PeerSettings) -> None:
    frames = svc.publisher("frame", sensor=cfg.sensor)
    n = 0
    while svc.running:
        with svc.stage("source") as st:
            frame = Frame(
                header=Header(stamp_ns=st.start_ns, frame_id="front_sensor", valid=True), sensor=cfg.sensor
            )
            ramp = np.arange(np.prod(RAMP_SHAPE), dtype=np.float32).reshape(RAMP_SHAPE) + n
            codec.to_tensor(ramp, out=frame.input)
        stamp(frame.header, "source", st.start_ns, st.end_ns)
        frames.put(frame)
        n += 1
        svc.wait(1.0 / cfg.rate_hz)


def relay(svc: Service, cfg: PeerSettings) -> None:
    frames = svc.subscriber("frame", sensor=cfg.sensor)
    segs = svc.publisher("segmentation", sensor=cfg.sensor)
    while svc.running:
        frame = frames.recv(timeout_s=0.5)
        if frame is None:
            continue
        with svc.stage("relay") as st:
            try:
                ramp = codec.from_tensor(frame.input, dtype=np.float32, shape=RAMP_SHAPE)
            except codec.PayloadError:
                svc.count("bad_tensor")
                continue
            seg = Segmentation(header=derive_header(frame.header, frame_id="vehicle"), sensor=frame.sensor)
            codec.to_tensor((ramp % 256).astype(np.uint8), out=seg.labels)
        stamp(seg.header, "relay", st.start_ns, st.end_ns)
        segs.put(seg)
        svc.count("relayed")


def main(argv: list[str]) -> int:
    roles = {"source": source, "relay": relay}
    if not argv or argv[0] not in roles:
        print(f"usage: runtime_peer.py {{{','.join(roles)}}} [service args]", file=sys.stderr)
        return 2
    return run_service(argv[0], PeerSettings, roles[argv[0]], argv[1:], instance_field="sensor")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
