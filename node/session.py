"""Zenoh session factory: every session of forksense is opened here.

Reads a JSON5 file from deploy/zenoh/ and enforces the rules of this project on top of it: multicast
scouting off, explicit listen/connect endpoints, shared memory on with a pool sized for 4-8 MB scans.
"""

from __future__ import annotations

import contextlib
import json
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from forksense.config import ZenohSettings
from forksense.paths import ZENOH_CONFIG_DIR

DEFAULT_PEER_CONFIG = ZENOH_CONFIG_DIR / "peer.json5"
DEFAULT_ROUTER_CONFIG = ZENOH_CONFIG_DIR / "router.json5"


def build_config(settings: ZenohSettings) -> zenoh.Config:
    default = DEFAULT_ROUTER_CONFIG if settings.mode == "router" else DEFAULT_PEER_CONFIG
    path = settings.config_file or default
    config = zenoh.Config.from_file(str(path))
    config.insert_json5("mode", json.dumps(settings.mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    if settings.connect is not None:
        config.insert_json5("connect/endpoints", json.dumps(settings.connect))
    if settings.listen is not None:
        config.insert_json5("listen/endpoints", json.dumps(settings.listen))
    config.insert_json5("transport/shared_memory/enabled", json.dumps(settings.shm_enabled))
    config.insert_json5(
        "transport/shared_memory/transport_optimization/pool_size", str(settings.shm_pool_mib << 20)
    )
    check_loopback_only(config)
    return config


def check_loopback_only(config: zenoh.Config) -> None:
    """Refuse configs that would multicast or listen on every interface."""
    if json.loads(config.get_json("scouting/multicast/enabled")) is not False:
        raise ValueError("zenoh config must set scouting.multicast.enabled = false")
    listen = json.loads(config.get_json("listen/endpoints"))
    endpoints = listen if isinstance(listen, list) else [e for v in listen.values() for e in v]
    for e in endpoints:
        if _unspecified_host(e):
            raise ValueError(f"zenoh endpoint {e} listens on all interfaces; name an address")


def _unspecified_host(endpoint: str) -> bool:
    """True for tcp/<any-address>:PORT style endpoints (IPv4 or IPv6 unspecified address)."""
    import ipaddress

    locator = endpoint.split("#", 1)[0].split("/", 1)[-1]
    host = locator.rsplit(":", 1)[0].strip("[]")
    try:
        return ipaddress.ip_address(host).is_unspecified
    except ValueError:
        return False  # a host name such as localhost


def open_session(settings: ZenohSettings) -> zenoh.Session:
    return zenoh.open(build_config(settings))


def start_feeder(
    handler: Any, on_sample: Callable[[Any], None], on_error: Callable[[], None], name: str
) -> threading.Thread:
    """One daemon thread that moves samples from a subscriber's ring channel (zenoh.handlers.RingChannel)
    to `on_sample`: it waits in `recv()` without the GIL and ends when the subscriber is undeclared or
    its session closed (ZError). Any other failure, receiving or handling one sample, is `on_error` (a
    counted drop) and it goes on: a dead feeder would leave the subscription deaf. Used instead of a
    zenoh-python callback, whose thread is fed by an unbounded queue (node/pubsub.py, Ring)."""

    def run() -> None:
        while True:
            try:
                sample = handler.recv()
            except zenoh.ZError:
                return
            except Exception:  # never seen
                with contextlib.suppress(Exception):
                    on_error()
                continue
            try:
                on_sample(sample)
            except Exception:
                with contextlib.suppress(Exception):
                    on_error()

    thread = threading.Thread(target=run, name=name[:60], daemon=True)
    thread.start()
    return thread
