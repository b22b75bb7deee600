"""The probe of a deployed stack (deploy/check_compose.sh): what the safety unit's router delivers, and an
intruder that tries to command the truck from where it should not be able to.

`watch` is a client of a unit's router (the safety unit's in the check) and prints one line per event:
  ready T                                   subscribed
  first T state=S reasons=R                 the first SafetyCommand
  window T n=N hz=H max_gap_ms=G state=S reasons=R age_ms=A   every second: SafetyCommand arrivals
  change T state=S reasons=R age_ms=A       the command's state or reasons changed
  intruder_control T key=K source=P         an intruder's harmless control message arrived (its link is up)
  intruder_leak T key=K                     an intruder's safety command or CAN frame arrived (refusal failed)
T is the wall clock (s), comparable with `date +%s.%N` on the same host.

`intrude` opens one session per PATH (name=endpoint[,cert=<dir>/<name>][,ca=<file>]) and puts, for a few
seconds, a permissive SafetyCommand (DRIVE, full speed), a forged CAN SafetyCommand frame and a control
message on fk/<vehicle>/intruder/<path>, all marked with the bytes `intruder`. It prints one line per path:
  intruder path=P session=open|refused [error=...]
Streams in: fk/<vehicle>/safety/command, fk/<vehicle>/can/**, fk/<vehicle>/intruder/** (watch);
out: the same keys (intrude).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from forksense.can.dbc import Reason
from forksense.config import ZenohSettings
from forksense.contracts import codec, topics
from forksense.contracts.messages import Header, SafetyCommand, SafetyState
from node.can.zenoh_bus import encode_frame
from node.session import open_session

MARKER = b"intruder"
SAFETY_COMMAND_CAN_ID = 0x100  # proto/forksense.dbc: BO_ 256 SafetyCommand


def emit(event: str, t: float, **fields: object) -> None:
    text = " ".join(f"{k}={v}" for k, v in fields.items())
    print(f"{event} {t:.3f} {text}".rstrip(), flush=True)


def reasons_text(bits: int) -> str:
    names = [r.name for r in Reason if r.value & bits and r.name]
    return "|".join(names) or "NONE"


def open_retrying(settings: ZenohSettings, timeout_s: float) -> Any:
    """A session as soon as the router is up (`docker-compose up` starts the probe with the stack)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return open_session(settings)
        except Exception as exc:  # zenoh raises ZError when no router answers yet
            if time.monotonic() > deadline:
                raise RuntimeError(f"no session on {settings.connect}: {exc}") from None
            time.sleep(0.5)


@dataclass
class Watch:
    """Counts SafetyCommand arrivals per window and reports changes and intruder traffic."""

    arrivals: list[float] = field(default_factory=list)
    last: tuple[str, str] | None = None
    last_age_ms: float = -1.0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_command(self, payload: bytes) -> None:
        now = time.time()
        if MARKER in payload:
            emit("intruder_leak", now, key="safety/command")
            return
        try:
            cmd = codec.message_of(codec.decode(SafetyCommand, payload))
        except ValueError as exc:
            emit("undecodable", now, error=str(exc).replace(" ", "_")[:80])
            return
        state = (SafetyState.Name(cmd.state).removeprefix("SAFETY_STATE_"), reasons_text(cmd.reason_bits))
        with self.lock:
            if not self.arrivals and self.last is None:
                emit("first", now, state=state[0], reasons=state[1])
            self.arrivals.append(now)
            self.last_age_ms = cmd.perception_age_ms
            if state != self.last:
                emit("change", now, state=state[0], reasons=state[1], age_ms=f"{cmd.perception_age_ms:.0f}")
            self.last = state

    def window(self, period_s: float) -> None:
        with self.lock:
            times, self.arrivals = self.arrivals, []
            last, age = self.last, self.last_age_ms
        gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
        state, reasons = last or ("NONE", "NONE")
        emit(
            "window",
            time.time(),
            n=len(times),
            hz=f"{len(times) / period_s:.1f}",
            max_gap_ms=f"{max(gaps) * 1e3:.0f}" if gaps else "-",
            state=state,
            reasons=reasons,
            age_ms=f"{age:.0f}",
        )


def run_watch(args: argparse.Namespace) -> int:
    settings = ZenohSettings(mode="client", connect=args.connect, shm_enabled=False)
    session = open_retrying(settings, args.timeout)
    watch = Watch()
    prefix = f"fk/{args.vehicle}"

    def on_other(sample: Any) -> None:
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        if key.startswith(f"{prefix}/intruder/"):
            emit("intruder_control", time.time(), key=key, source=payload.decode(errors="replace"))
        elif MARKER in payload:
            emit("intruder_leak", time.time(), key=key)

    subs = [
        session.declare_subscriber(
            f"{prefix}/safety/command", lambda s: watch.on_command(s.payload.to_bytes())
        ),
        session.declare_subscriber(f"{prefix}/can/**", on_other),
        session.declare_subscriber(f"{prefix}/intruder/**", on_other),
    ]
    emit("ready", time.time(), connect=",".join(args.connect))
    end = time.monotonic() + args.duration if args.duration else None
    try:
        while end is None or time.monotonic() < end:
            time.sleep(args.window)
            watch.window(args.window)
    except KeyboardInterrupt:
        pass
    finally:
        for sub in subs:
            sub.undeclare()
        session.close()
    return 0


@dataclass
class IntruderPath:
    """One way in: a client of a router endpoint, optionally with a certificate pair and a CA."""

    name: str
    endpoint: str
    cert: str | None = None  # <dir>/<name> of <name>.pem and <name>.key
    ca: str | None = None

    @classmethod
    def parse(cls, text: str) -> IntruderPath:
        name, _, rest = text.partition("=")
        endpoint, *options = rest.split(",")
        opts = dict(o.split("=", 1) for o in options)
        return cls(name, endpoint, opts.get("cert"), opts.get("ca"))

    def settings(self, work: Path) -> ZenohSettings:
        """A client config file: the peer defaults, this endpoint, and the TLS material if any."""
        tls: dict[str, object] = {"enable_mtls": self.cert is not None, "verify_name_on_connect": True}
        if self.ca:
            tls["root_ca_certificate"] = self.ca
        if self.cert:
            tls |= {"connect_certificate": f"{self.cert}.pem", "connect_private_key": f"{self.cert}.key"}
        config = {
            "mode": "client",
            "connect": {"endpoints": [self.endpoint], "timeout_ms": 3000},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": tls}},
        }
        path = work / f"{self.name}.json5"
        path.write_text(json.dumps(config))
        return ZenohSettings(config_file=path, mode="client", shm_enabled=False)


def forged_messages(vehicle: str, path: str) -> list[tuple[str, bytes]]:
    """A permissive SafetyCommand, the CAN frame that would carry it, and a harmless control message."""
    cmd = SafetyCommand(
        header=Header(
            stamp_ns=time.time_ns(), publish_ns=time.time_ns(), source=f"intruder/{path}", valid=True
        ),
        state=SafetyState.SAFETY_STATE_DRIVE,
        speed_cap_mps=2.0,
        nearest_obstacle_m=-1.0,
        nearest_person_m=-1.0,
    )
    frame = can.Message(arbitration_id=SAFETY_COMMAND_CAN_ID, is_extended_id=False, data=bytes(8))
    sender = int.from_bytes(MARKER, "little")  # the frame's sender id field carries the marker
    return [
        (topics.key("safety_command", vehicle=vehicle), codec.encode(cmd)),
        (  # ZenohBus's key of the frame id on channel vcan0 (forksense/contracts/topics.py KEYS "can")
            f"{topics.key('can', vehicle=vehicle, channel='vcan0')}/{SAFETY_COMMAND_CAN_ID:x}",
            encode_frame(frame, sender, time.time()),
        ),
        (f"fk/{vehicle}/intruder/{path}", f"intruder/{path}".encode()),
    ]


def intrude(path: IntruderPath, work: Path, vehicle: str, seconds: float, out: dict[str, str]) -> None:
    try:
        session = open_session(path.settings(work))
    except Exception as exc:  # a refused handshake: ZError
        out[path.name] = f"session=refused error={str(exc).splitlines()[0].replace(' ', '_')[:120]}"
        return
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for key, payload in forged_messages(vehicle, path.name):
                session.put(key, payload)
            time.sleep(0.1)
        out[path.name] = "session=open"
    finally:
        session.close()


def run_intrude(args: argparse.Namespace) -> int:
    paths = [IntruderPath.parse(p) for p in args.path]
    out: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="intruder-") as work:
        threads = [
            threading.Thread(target=intrude, args=(p, Path(work), args.vehicle, args.seconds, out))
            for p in paths
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    for p in paths:
        print(f"intruder path={p.name} {out.get(p.name, 'session=error')}", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="deploy_probe", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    w = sub.add_parser("watch", help="report SafetyCommand rate, state changes and intruder traffic")
    w.add_argument("--connect", action="append", default=None, help="router endpoint (repeatable)")
    w.add_argument("--window", type=float, default=1.0, help="seconds per rate window")
    w.add_argument("--duration", type=float, default=0.0, help="stop after S seconds (0: never)")
    w.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the router")
    w.set_defaults(func=run_watch)
    i = sub.add_parser("intrude", help="try to put safety commands and CAN frames from PATHs")
    i.add_argument("--path", action="append", required=True, help="name=endpoint[,cert=DIR/NAME][,ca=FILE]")
    i.add_argument("--seconds", type=float, default=3.0)
    i.set_defaults(func=run_intrude)
    for q in (w, i):
        q.add_argument("--vehicle", default="fk1")
    args = p.parse_args(argv)
    if args.command == "watch" and not args.connect:
        args.connect = ["tcp/127.0.0.1:7449"]
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
