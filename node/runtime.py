"""The service runtime, the one module services import it from: what every forksense process shares.

It gathers the node runtime's parts: node/service.py (Service, run_service), node/pubsub.py (publishers,
subscribers, their rings and shared memory), node/health.py (stream meters, stage timer, rate-limited
warnings), node/options.py (the service command-line options), node/realtime.py (SCHED_FIFO for
cyclic loops) and the header helpers of forksense/contracts/messages.py.

A service is `main()` plus one loop. `run_service()` parses the command line (--config, --set,
--zenoh-connect/--zenoh-listen), validates the config (one-line error, exit 2), logs the effective config,
opens the Zenoh session, declares a liveliness token, publishes Health at 1 Hz, turns SIGINT/SIGTERM
into a clean shutdown that closes the session, and calls the service's body:

    def body(svc: Service, cfg: MySettings) -> None:
        scans = svc.subscriber("scan", sensor=cfg.sensor)        # ring channel, latest wins
        frames = svc.publisher("frame", sensor=cfg.sensor)       # QoS from the stream table
        while svc.running:
            scan = scans.recv(timeout_s=0.5)                     # None on timeout or stop
            if scan is None:
                continue
            with svc.stage("preprocess") as st:                 # own processing time -> Health
                frame = Frame(header=derive_header(scan.header, frame_id="vehicle"))
                ...
            stamp(frame.header, "preprocess", st.start_ns, st.end_ns)
            frames.put(frame)                                    # sets publish_ns, seq, source

    def main(argv=None) -> int:
        return run_service("preprocess", MySettings, body, argv, instance_field="sensor", counters=COUNTERS)

Each counter a service counts is declared with its kind in its COUNTERS table
(forksense/contracts/counters.py); Health carries the kind.

Malformed payloads never reach the body: they are counted (Health `errors`, counter
`malformed:<stream>`) and logged at most once a second per stream. Skipped messages (latest wins) are
counted from the publishers' sequence numbers.
"""

from __future__ import annotations

from forksense.contracts.messages import derive_header, now_ns, stamp
from node.health import RateLimitedLog as _RateLimitedLog
from node.health import StageTimer as _StageTimer
from node.health import StreamMeter
from node.options import overrides_from
from node.options import parse_args as _parse_args
from node.pubsub import Publisher, Subscriber
from node.pubsub import Ring as _Ring
from node.pubsub import ShmOut as _ShmOut
from node.realtime import lower_to, ordinary, realtime
from node.service import Service, run_service, setup_logging

__all__ = [
    "Publisher",
    "Service",
    "StreamMeter",
    "Subscriber",
    "_Ring",
    "_RateLimitedLog",
    "_ShmOut",
    "_StageTimer",
    "_parse_args",
    "derive_header",
    "lower_to",
    "now_ns",
    "ordinary",
    "overrides_from",
    "realtime",
    "run_service",
    "setup_logging",
    "stamp",
]
