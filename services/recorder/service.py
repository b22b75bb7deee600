"""The recorder service: taps key expressions on Zenoh and writes them to rerun. Thin glue.

In: any key expressions (default: every stream forksense/contracts/topics.py marks as recorded, for this
vehicle), each through the runtime's tap (its own ring channel, latest wins, decoded by the stream its key
matches) so the recorder never back-pressures the pipeline; Health `inputs` carry each tap's rate and
age; what a ring channel or the network skipped is counted from the publishers' sequence numbers, and an
undecodable payload is counted and noted as a TextLog in the recording (the tap's on_error).
Out: rotated .rrd files and/or a live viewer on 127.0.0.1 (sinks.py), Health at 1 Hz with the counters.
It runs at the lowest CPU priority (priority.py: its scheduling autogroup and its threads at nice 19), so
on a loaded machine the recorder waits and drops, not the pipeline. rerun's batcher cuts chunks every
2 s and the recording is flushed every 10 s (config `batcher`), which with the allocator option set in
__init__.py keeps the RSS level while a file grows.
The decoding, decimation and logging are in dispatch.py / rr_log.py and are tested without Zenoh.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
import uuid

import numpy as np
import rerun as rr
import zenoh

import services.recorder
from forksense.config import ConfigError
from forksense.contracts import topics
from forksense.contracts.codec import PayloadError
from forksense.lidar.ouster_io import pixel_shifts as shifts_from_metadata
from node.runtime import Service, Subscriber, run_service
from services.recorder import blueprint, priority
from services.recorder.config import RecorderConfig
from services.recorder.counters import COUNTERS
from services.recorder.dispatch import MessageLogger
from services.recorder.sinks import SinkError, Sinks

log = logging.getLogger("forksense")
CONTROL_DEPTH = 16  # small 50 Hz messages: a few hundred ms of them survive a slow frame
IDLE_WAIT_S = 0.05  # longest sleep without data: stop requests, sink retries and flushes are seen


def tap_keys(cfg: RecorderConfig) -> list[tuple[str, int]]:
    """(key expression, ring depth): the given keys, or every recorded stream of this vehicle."""
    if cfg.keys:
        return [(k, cfg.ring_depth) for k in cfg.keys]
    return [(s.wildcard(cfg.vehicle), s.depth if s.shm else CONTROL_DEPTH) for s in topics.recorded()]


def tapped_streams(cfg: RecorderConfig) -> list[str]:
    """Names of the streams the taps can receive (a key expression that intersects a stream's key)."""
    if not cfg.keys:
        return [s.name for s in topics.recorded()]
    keys = [zenoh.KeyExpr(k) for k in cfg.keys]
    every = topics.BY_NAME.values()
    return [s.name for s in every if any(k.intersects(zenoh.KeyExpr(s.wildcard(cfg.vehicle))) for k in keys)]


def pixel_shifts(svc: Service, vehicle: str, sensor: str) -> np.ndarray | None:
    """pixel_shift_by_row from the sensor metadata JSON served on .../info (to destagger scans)."""
    key = topics.SENSOR_INFO_KEY.format(vehicle=vehicle, sensor=sensor)
    try:
        payload = svc.query(key, timeout_s=1.0)
    except zenoh.ZError as exc:
        log.warning("no sensor metadata on %s: %s", key, exc)
        return None
    return shifts_from_metadata(payload) if payload else None


def open_recording(svc: Service, cfg: RecorderConfig) -> tuple[MessageLogger, Sinks]:
    rec = rr.RecordingStream(
        cfg.application_id,
        recording_id=cfg.recording_id or str(uuid.uuid4()),
        batcher_config=cfg.batcher.rerun(),
    )
    logger = MessageLogger(rec, cfg)
    layout = blueprint.build(cfg.sensors, blueprint.image_kinds(tapped_streams(cfg)))
    sinks = Sinks(rec, cfg.file, cfg.grpc, layout, logger.log_static)
    logger.tick = sinks.tick
    try:
        sinks.open()
    except SinkError as exc:
        raise ConfigError(str(exc)) from None  # one line, exit code 2, before any data is taken
    if sinks.proxy_pid is not None and cfg.priority.policy != "normal":  # its own session and group
        line = priority.lower_autogroup(cfg.priority.nice, sinks.proxy_pid)
        log.info("cpu priority of rerun --serve-grpc (pid %d): %s", sinks.proxy_pid, line)
    svc.on_close(sinks.close)
    return logger, sinks


def sync_counters(svc: Service, logger: MessageLogger, sinks: Sinks) -> None:
    for text in sinks.notes:
        logger.note(text, "ERROR")
        log.error("%s", text)
    sinks.notes.clear()
    for k, v in {**logger.counters, **{f"sink:{k}": v for k, v in sinks.counters.items()}}.items():
        svc.counters[k] = v


def poll(sub: Subscriber, logger: MessageLogger, sinks: Sinks, svc: Service) -> int:
    """Take at most one message from a tap (round robin keeps one busy key from starving)."""
    msg = sub.poll()
    if msg is None:
        return 0
    if not sinks.active:
        logger.counters["sink_paused"] += 1  # nowhere to write: counted, not queued
        sinks.retry(time.monotonic())
        return 1
    with svc.stage("record"):
        logger.handle_decoded(sub.last_key, msg)
    return 1


def on_undecodable(logger: MessageLogger, sinks: Sinks):
    """The tap's on_error: a TextLog in the recording while it is being written, else only counted."""

    def note(key: str, payload: bytes, error: PayloadError) -> None:
        if sinks.active:
            logger.reject_payload(key, payload, error)
        else:
            logger.counters["sink_paused"] += 1

    return note


def allocator_line() -> str:
    """rerun's mimalloc purge delay as it started (services/recorder/__init__.py)."""
    if not services.recorder.PURGE_DELAY_SET:
        return "MIMALLOC_PURGE_DELAY not applied (rerun was imported before services.recorder)"
    return f"MIMALLOC_PURGE_DELAY={os.environ.get('MIMALLOC_PURGE_DELAY')} ms"


def body(svc: Service, cfg: RecorderConfig) -> None:
    log.info("rerun batcher: %s; rerun's allocator: %s", cfg.batcher.model_dump(), allocator_line())
    before = priority.threads_now()
    logger, sinks = open_recording(svc, cfg)  # at normal priority: the file exists from the first second
    logger.shift_source = lambda sensor: pixel_shifts(svc, cfg.vehicle, sensor)
    wake = threading.Event()  # set by every tap's ring on arrival: the loop sleeps until one has data
    notes = on_undecodable(logger, sinks)
    subs = [svc.tap(k, d, on_error=notes, admit=logger.admit, wake=wake) for k, d in tap_keys(cfg)]
    log.info("recording %s to %s", [k for k, _ in tap_keys(cfg)], sinks.current or cfg.grpc.url)
    # lowered once the file is open and the taps subscribed (a nice-19 set-up starved for 26 s at load
    # 19 on 2 cores); the threads the open started (rerun's batcher, file writer) are lowered with it
    log.info("cpu priority: %s", priority.lower(cfg.priority, priority.threads_now() - before))
    next_sync = 0.0
    while svc.running:
        wake.clear()  # before the polls: a sample that lands after its tap was polled sets it again
        got = sum(poll(sub, logger, sinks, svc) for sub in subs)
        now = time.monotonic()
        if now >= next_sync:  # counters and notes to Health, 4 times per Health period
            sync_counters(svc, logger, sinks)
            next_sync = now + cfg.health_period_ms / 4000
        sinks.flush_due(now, cfg.batcher.flush_every_s)
        logger.shedding = sinks.behind  # a starved or stalled writer: memory would pile up in rerun
        if got == 0:
            wake.wait(IDLE_WAIT_S)
    sync_counters(svc, logger, sinks)
    log.info("recorded: %s", dict(sorted(logger.counters.items())))


CONFIG_MODEL = RecorderConfig  # the launcher validates a graph's configs against it before starting


def main(argv: list[str] | None = None) -> int:
    return run_service("recorder", CONFIG_MODEL, body, argv, counters=COUNTERS)


if __name__ == "__main__":
    sys.exit(main())
