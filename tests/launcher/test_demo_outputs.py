"""A second demo run into the same folder starts from clean outputs: the recorder and the CAN log never
truncate (a restarted service goes on after its files), so the demo removes its own earlier ones."""

from __future__ import annotations

from services.launcher.run import clear_demo_outputs, prepare_demo, shipped_model


def test_an_earlier_runs_outputs_are_removed_and_nothing_else(tmp_path):
    ours = ["recording.rrd", "recording.001.rrd", "can.log", "summary.json", "logs/safety.log"]
    theirs = ["notes.txt", "old/recording.rrd", "logs/readme.md", "can.log.bak"]
    for name in ours + theirs:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("earlier run")
    gone = clear_demo_outputs(tmp_path)
    assert sorted(p.relative_to(tmp_path).as_posix() for p in gone) == sorted(ours)
    assert all(not (tmp_path / n).exists() for n in ours)
    assert all((tmp_path / n).read_text() == "earlier run" for n in theirs)


def test_prepare_demo_starts_from_clean_outputs(tmp_path):
    (tmp_path / "recording.rrd").write_text("earlier run")
    setup = prepare_demo(tmp_path, shipped_model())  # starts nothing
    assert setup.out == tmp_path.resolve() and not (tmp_path / "recording.rrd").exists()
