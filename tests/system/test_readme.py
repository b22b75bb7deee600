"""The README's stream table is generated from the stream table in code, and the README names the two
commands that .ci/run and a new user rely on."""

from pathlib import Path

from forksense.contracts.topics import readme_with_table

ROOT = Path(__file__).resolve().parents[2]


def test_readme_stream_table_matches_the_code():
    text = (ROOT / "README.md").read_text()
    assert text == readme_with_table(text), "run: python -m forksense.contracts.topics README.md"


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "./dev test" in readme and "./dev test" in ci
    assert "./dev demo" in readme
