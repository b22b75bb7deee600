"""Terminal views: the live status table (demo, top) and `forksense echo`."""

from __future__ import annotations

import argparse
import sys
import time
from collections import deque

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from forksense.contracts import codec, topics
from services.launcher.monitor import OWN_SESSIONS, STATE_NAMES, Observed, losses
from services.launcher.supervisor import Supervisor

STATE_STYLE = {"DRIVE": "bold green", "SLOW": "bold yellow", "STOP": "bold red", "FAULT": "bold magenta"}


def services_table(obs: Observed, sup: Supervisor | None) -> Table:
    t = Table(title="services", expand=True)
    for col in (
        "service",
        "alive",
        "restarts",
        "in Hz",
        "out Hz",
        "latency p50 ms",
        "stage p50/p99 ms",
        "drops",
        "RSS MB",
        "status",
    ):
        t.add_column(col, overflow="ellipsis", no_wrap=col != "status")
    procs = {st.spec.name: st for st in sup.states} if sup else {}
    names = sorted((set(obs.health) | set(procs)) - set(OWN_SESSIONS))
    now = time.monotonic()
    for name in names:
        h, st = obs.health.get(name), procs.get(name)
        fresh = h is not None and now - obs.health_at.get(name, 0) < 3.0
        alive = (st.alive if st else fresh) and (fresh or name.startswith("router"))
        row = [name, "[green]yes[/]" if alive else "[red]no[/]", str(st.restarts) if st else "-"]
        if h is None:
            t.add_row(*row, "", "", "", "", "", "", "")
            continue
        rate_in = sum(i.rate_hz for i in h.inputs)
        rate_out = sum(o.rate_hz for o in h.outputs)
        lat = [i.latency_p50_ms for i in h.inputs if i.latency_p50_ms >= 0]
        drops = sum(i.dropped + i.errors for i in h.inputs) + sum(losses(h).values())
        row += [
            f"{rate_in:.1f}",
            f"{rate_out:.1f}",
            f"{max(lat):.0f}" if lat else "",
            f"{h.stage_p50_ms:.1f}/{h.stage_p99_ms:.1f}" if h.stage_p50_ms >= 0 else "",
            str(drops),
            f"{h.rss_bytes / 2**20:.0f}",
            h.status[:60],
        ]
        t.add_row(*row)
    return t


def safety_line(obs: Observed) -> Text:
    c = obs.last_command
    if c is None:
        return Text("safety: no SafetyCommand yet", style="dim")
    state = STATE_NAMES.get(c.state, "?")
    person = f"{c.nearest_person_m:.1f} m" if c.nearest_person_m >= 0 else "-"
    obstacle = f"{c.nearest_obstacle_m:.1f} m" if c.nearest_obstacle_m >= 0 else "-"
    # the safety stage caps the age at 1e9 ms when it has had no segmentation at all
    age = f"{c.perception_age_ms:.0f} ms" if c.perception_age_ms < 1e9 else "- (none yet)"
    t = Text("safety: ")
    t.append(f"{state:5s}", style=STATE_STYLE.get(state, ""))
    t.append(
        f"  cap {c.speed_cap_mps:.2f} m/s  speed {obs.speed_mps:.2f} m/s  person {person}  "
        f"obstacle {obstacle}  perception age {age}  "
        f"events {len(obs.events)}  pose ({obs.pose[0]:.1f}, {obs.pose[1]:.1f})"
    )
    return t


class LiveView:
    """A rich Live table when `live`, else a progress line every few seconds."""

    def __init__(self, live: bool, title: str) -> None:
        self.live = live and sys.stderr.isatty()  # a log file gets progress lines, not redrawn tables
        self.title = title
        self.notes: deque[str] = deque(maxlen=6)
        self._live: Live | None = None
        self._last_line = 0.0

    def __enter__(self) -> LiveView:
        if self.live:
            self._live = Live(Text(self.title), refresh_per_second=2, console=Console(stderr=True))
            self._live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._live:
            self._live.__exit__(*exc)

    def note(self, line: str) -> None:
        self.notes.append(line)
        if not self.live:
            print(f"forksense: {line}", file=sys.stderr)

    def update(self, obs: Observed, sup: Supervisor | None, left_s: float) -> None:
        if self._live:
            parts = [
                Text(f"{self.title}   {max(0, left_s):.0f} s left", style="bold"),
                services_table(obs, sup),
                safety_line(obs),
            ]
            parts += [Text(n, style="yellow") for n in self.notes]
            self._live.update(Group(*parts))
        elif time.monotonic() - self._last_line > 5:
            self._last_line = time.monotonic()
            print(f"[{max(0, left_s):4.0f} s left] {safety_line(obs).plain}", file=sys.stderr)


class NoRouter(RuntimeError):
    pass


def router_reachable(endpoint: str, timeout_s: float = 1.0) -> bool:
    """A TCP connect to a tcp/HOST:PORT endpoint succeeds (other transports: assumed reachable)."""
    import socket

    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return True
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def _session(args: argparse.Namespace):
    from forksense.config import ServiceSettings
    from node.runtime import Service
    from node.session import ZenohSettings

    endpoints = args.connect or ["tcp/127.0.0.1:7447"]
    if not any(router_reachable(e) for e in endpoints):
        raise NoRouter(f"no router at {', '.join(endpoints)} (start the graph, or pass --connect ENDPOINT)")
    zs = ZenohSettings(connect=endpoints)
    return Service("cli", ServiceSettings(vehicle=args.vehicle, zenoh=zs)).open()


def _console() -> Console:
    import shutil

    return Console(width=shutil.get_terminal_size((160, 40)).columns)


def run_top(args: argparse.Namespace) -> int:
    from forksense.can import dbc
    from services.launcher.monitor import Monitor

    try:
        svc = _session(args)
    except NoRouter as exc:
        print(f"forksense top: {exc}", file=sys.stderr)
        return 2
    monitor = Monitor(svc, {int(r): r.name for r in dbc.Reason})
    try:
        if args.once:
            t_end = time.monotonic() + args.wait
            while time.monotonic() < t_end:
                monitor.poll()
                time.sleep(0.1)
            if not monitor.obs.health:
                print(f"forksense top: no service reported within {args.wait:.1f} s", file=sys.stderr)
                return 1
            _console().print(services_table(monitor.obs, None), safety_line(monitor.obs))
            return 0
        with Live(refresh_per_second=2, console=_console()) as live:
            while True:
                monitor.poll()
                live.update(Group(services_table(monitor.obs, None), safety_line(monitor.obs)))
                time.sleep(0.25)
    except KeyboardInterrupt:
        return 0
    finally:
        svc.close()


def describe(msg, full: bool) -> str:
    """Text format of a message with Tensors shortened to dtype and shape."""
    from google.protobuf import text_format

    from forksense.contracts.messages import pb

    message = codec.message_of(msg)
    if full and not isinstance(msg, codec.Split):
        return text_format.MessageToString(message)
    clone = type(message)()
    clone.CopyFrom(message)
    for fd, value in clone.ListFields():
        if fd.message_type is not None and fd.message_type.name == "Tensor":
            tensor = getattr(msg, fd.name)  # a TensorView when the bytes came in the payload's tail
            if full:  # the array's bytes, as text format would show them in a plain message
                value.data = bytes(codec.from_tensor(tensor).data)
                value.in_tail, value.tail_offset = False, 0
            else:
                where = " in the tail" if tensor.in_tail else ""
                value.data = (
                    f"<{len(tensor.data)} bytes{where}: {pb.DType.Name(value.dtype)} {list(value.shape)}>"
                ).encode()
    return text_format.MessageToString(clone)


def reason_comment(msg) -> str:
    """'# reason: NO_INPUT|STALE_INPUT' for a message with a reason bit field, else ''."""
    from forksense.can import dbc
    from services.launcher.monitor import reasons

    message = codec.message_of(msg)
    if "reason" not in type(message).DESCRIPTOR.fields_by_name:
        return ""
    return f"# reason: {reasons(int(message.reason), {int(r): r.name for r in dbc.Reason})}\n"


def run_echo(args: argparse.Namespace) -> int:
    try:
        svc = _session(args)
    except NoRouter as exc:
        print(f"forksense echo: {exc}", file=sys.stderr)
        return 2
    sub = svc.tap(args.key, depth=16)
    n, waited = 0, 0
    try:
        while args.count <= 0 or n < args.count:
            msg = sub.recv(timeout_s=1.0)
            if msg is None:
                waited += 1
                if waited in (1, 10) or waited % 60 == 0:
                    print(
                        f"forksense echo: waiting for a publisher on {args.key} ({waited} s)", file=sys.stderr
                    )
                continue
            n += 1
            print(f"--- {sub.last_key} ({type(codec.message_of(msg)).__name__})")
            print(describe(msg, args.full) + reason_comment(msg), end="", flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        if svc.counters:
            print(f"counted: {dict(svc.counters)}", file=sys.stderr)
        svc.close()
    return 0


__all__ = ["LiveView", "run_echo", "run_top", "services_table", "topics"]
