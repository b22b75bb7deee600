"""node.options: the runtime options a `forksense <service>` subcommand hands on."""

import argparse

import pytest

from node.options import service_argv


def ns(config=None, set=None, connect=None, listen=None) -> argparse.Namespace:
    return argparse.Namespace(config=config, set=set, zenoh_connect=connect, zenoh_listen=listen)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (ns(), []),
        (ns(set=[]), []),  # the recorder's --set defaults to []
        (ns(config="a.yaml"), ["--config", "a.yaml"]),
        (
            ns("c.yaml", ["x=1", "y.z=2"], ["tcp/127.0.0.1:1"], ["tcp/127.0.0.1:2", "tcp/127.0.0.1:3"]),
            ["--config", "c.yaml", "--set", "x=1", "--set", "y.z=2", "--zenoh-connect", "tcp/127.0.0.1:1"]
            + ["--zenoh-listen", "tcp/127.0.0.1:2", "--zenoh-listen", "tcp/127.0.0.1:3"],
        ),
    ],
)
def test_service_argv(args, expected):
    assert service_argv(args) == expected


def test_the_runtime_parses_the_argv_back_to_the_same_options():
    from node.runtime import _parse_args

    args = ns("c.yaml", ["a=1", "b=[2]"], ["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7448"])
    back = _parse_args("x", service_argv(args))
    assert (back.config, back.set, back.zenoh_connect, back.zenoh_listen) == (
        "c.yaml",
        ["a=1", "b=[2]"],
        ["tcp/127.0.0.1:7447"],
        ["tcp/127.0.0.1:7448"],
    )


def test_every_command_module_imports_and_registers():
    from services import cli

    commands = set(cli.build_parser()._subparsers._group_actions[0].choices)
    assert {
        "demo",
        "up",
        "ingest",
        "preprocess",
        "inference",
        "safety",
        "vehicle-sim",
        "can",
        "recorder",
    } <= commands


def test_a_command_module_that_does_not_import_stops_the_cli_with_one_line(tmp_path, monkeypatch, capsys):
    from services import cli

    (tmp_path / "broken_commands.py").write_text("import no_such_dependency_of_forksense\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "broken_commands"))
    assert cli.main(["--help"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "broken_commands" in err[0] and "no_such_dependency_of_forksense" in err[0]
