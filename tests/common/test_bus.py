"""The session factory refuses configs that would multicast or listen on every interface.

Pure: the unspecified addresses below are strings handed to the config checks, which refuse them before
any session exists; a test here that tried to open a socket fails (`no_sockets`).
"""

import ipaddress
import socket

import pytest

from node.session import ZenohSettings, _unspecified_host, build_config


@pytest.fixture(autouse=True)
def no_sockets(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("tests/common/test_bus.py must not open a socket")

    monkeypatch.setattr(socket, "socket", refuse)


# an IPv6 all-interfaces endpoint, only ever handed to the refusal checks (no socket is opened here)
IPV6_ANY = f"tcp/[{ipaddress.IPv6Address(0)}]:7447"


@pytest.mark.parametrize(
    ("endpoint", "unspecified"),
    [
        ("tcp/0.0.0.0:7447", True),
        (IPV6_ANY, True),
        ("tcp/127.0.0.1:0", False),
        ("tls/localhost:7448", False),
        ("tcp/[::1]:7447", False),
    ],
)
def test_unspecified_hosts(endpoint, unspecified):
    assert _unspecified_host(endpoint) is unspecified


def test_listening_on_all_interfaces_is_refused():
    with pytest.raises(ValueError, match="all interfaces"):
        build_config(ZenohSettings(listen=[IPV6_ANY]))


def test_endpoints_from_settings_override_the_file_and_multicast_stays_off():
    import json

    c = build_config(ZenohSettings(connect=["tcp/127.0.0.1:17447"], listen=["tcp/127.0.0.1:0"]))
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:17447"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
