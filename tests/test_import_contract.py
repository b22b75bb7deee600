"""The import contract of the tree: what each package may import, checked on the source and on real imports.

- `forksense/` (the library) never imports zenoh, rerun or onnxruntime, nor the node runtime, the services
  or the models package: not in its source (an AST scan, imports inside functions included) and not
  transitively (each module is imported in a fresh interpreter and sys.modules is inspected).
- A module under `services/<a>/` never imports `services/<b>/` (b != a). `services/cli.py` is the one
  place that names every area's command module (by name, through importlib). The launcher starts services
  as processes by module name (`python -m services.x.service`), a string; it is the one area that may
  import another's declarative and checking modules for its pre-flight (config models, source models, the
  model runtime's dummy batch), never another area's Zenoh glue (`service.py`) or CLI (`commands.py`).
- A module whose docstring says it is pure ("pure", "no I/O", "no Zenoh"), and every library module, does no
  I/O at import: it is imported with open()/os.open()/socket() patched to raise when called from a file of
  this repository (third-party libraries' own start-up, e.g. numba's cache lookup or psutil's, is theirs).
  One that says "no Zenoh" does not bring zenoh in.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FORBIDDEN_IN_LIBRARY = ("zenoh", "rerun", "onnxruntime", "node", "services", "models")
PURE = re.compile(r"\bpure\b(?! pursuit)|\bno I/O\b|\bno Zenoh\b", re.IGNORECASE)
NO_ZENOH = re.compile(r"\bno Zenoh\b", re.IGNORECASE)


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def sources(package: str) -> list[Path]:
    return sorted(p for p in (REPO / package).rglob("*.py") if "pb" not in p.relative_to(REPO).parts)


def imported_names(path: Path) -> list[tuple[int, str]]:
    """Every module an `import`/`from ... import` in the file names (absolute; relative ones resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = module_name(path).rsplit(".", 1)[0] if path.name != "__init__.py" else module_name(path)
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.append((node.lineno, base))
    return out


def top(name: str) -> str:
    return name.split(".", 1)[0]


def docstring(path: Path) -> str:
    return ast.get_docstring(ast.parse(path.read_text())) or ""


# -- the probe: imports modules in a fresh interpreter and reports what each brought in ------------------
_PROBE = r"""
import builtins, importlib, io, json, os, socket, sys
sys.path.insert(0, {repo!r})
modules, guard, prewarm = {modules!r}, {guard!r}, {prewarm!r}
for name in prewarm:  # third-party modules first: their own start-up may read files, ours may not
    try:
        importlib.import_module(name)
    except Exception:
        pass
io_calls = []
import sysconfig
stdlib = sysconfig.get_paths()["stdlib"]
def caller_of_io():  # the first frame outside the standard library (pathlib, json, tempfile ...)
    frame = sys._getframe(2)
    while frame is not None and (frame.f_code.co_filename.startswith((stdlib, "<frozen"))):
        frame = frame.f_back
    return frame
def ours(frame):  # a file of this repository, not of an environment inside it
    name = frame.f_code.co_filename if frame is not None else ""
    return name.startswith({repo!r}) and "site-packages" not in name
def refuse(what, real):
    def call(*args, **kwargs):
        caller = caller_of_io()
        if not ours(caller):
            return real(*args, **kwargs)  # a third-party library's own start-up (numba's cache, psutil)
        io_calls.append(f"{{what}}{{args[:1]!r}} at {{caller.f_code.co_filename}}:{{caller.f_lineno}}")
        raise OSError(f"I/O at import: {{what}}")
    return call
if guard:
    builtins.open = io.open = refuse("open", io.open)
    os.open = refuse("os.open", os.open)
    socket.socket = refuse("socket", socket.socket)
    socket.create_connection = refuse("socket.create_connection", socket.create_connection)
result = {{}}
for name in modules:
    before, error = set(sys.modules), ""
    io_calls.clear()
    try:
        importlib.import_module(name)
    except Exception as exc:
        error = f"{{type(exc).__name__}}: {{exc}}"
    result[name] = {{"error": error, "io": list(io_calls), "modules": sorted(set(sys.modules) - before)}}
print(json.dumps(result))
"""


def probe(modules: list[str], guard: bool = False, prewarm: tuple[str, ...] = (), fresh: bool = True) -> dict:
    """Import `modules` in fresh interpreters and report, per module, its error, the I/O it tried (with
    `guard`) and the modules it brought in. `fresh`: one interpreter per module, so what each reports is
    its own closure; otherwise one interpreter for all (a module reports what it was first to bring in)."""
    out: dict = {}
    for batch in [[m] for m in modules] if fresh else [modules]:
        code = _PROBE.format(repo=str(REPO), modules=batch, guard=guard, prewarm=list(prewarm))
        run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, f"probe of {batch[0]}... failed: {run.stderr.strip().splitlines()[-1:]}"
        out.update(json.loads(run.stdout.strip().splitlines()[-1]))
    return out


def third_party_imports(paths: list[Path]) -> tuple[str, ...]:
    ours = {"forksense", "node", "services", "models", "tests"}
    names = {n for p in paths for _, n in imported_names(p) if top(n) not in ours and n}
    return tuple(sorted(names))


LIBRARY = sources("forksense")


# -- the library ---------------------------------------------------------------------------------------
def test_no_library_source_names_a_forbidden_package():
    bad = [
        f"{p.relative_to(REPO)}:{line}: imports {name}"
        for p in LIBRARY
        for line, name in imported_names(p)
        if top(name) in FORBIDDEN_IN_LIBRARY
    ]
    assert not bad, "the library imports outside itself:\n" + "\n".join(bad)


def test_no_library_module_brings_in_a_forbidden_package():
    names = [module_name(p) for p in LIBRARY]
    seen = probe(names)
    bad = []
    for name, r in seen.items():
        assert not r["error"], f"{name} does not import: {r['error']}"
        pulled = sorted({top(m) for m in r["modules"]} & set(FORBIDDEN_IN_LIBRARY))
        if pulled:
            bad.append(f"importing {name} brings in {', '.join(pulled)}")
    assert not bad, "\n".join(bad)


# -- the services ---------------------------------------------------------------------------------------
def service_areas() -> list[str]:
    return sorted(p.name for p in (REPO / "services").iterdir() if (p / "__init__.py").is_file())


LAUNCHER = "launcher"
GLUE = ("service", "commands")  # what even the launcher never imports of another area


def crosses(area: str, name: str) -> bool:
    """`name`, imported from services/<area>/, breaks the contract."""
    parts = name.split(".")
    if parts[0] != "services" or len(parts) < 2 or parts[1] == area:
        return False
    if area == LAUNCHER:  # the orchestrator's pre-flight: configs and checks, not glue
        return len(parts) < 3 or parts[-1] in GLUE
    return True


def test_no_service_imports_another():
    bad = []
    for area in service_areas():
        for p in sources(f"services/{area}"):
            for line, name in imported_names(p):
                if crosses(area, name):
                    bad.append(f"{p.relative_to(REPO)}:{line}: imports {name}")
    assert not bad, "one service imports another:\n" + "\n".join(bad)


def test_no_service_brings_in_another_when_imported():
    names = [module_name(p) for a in service_areas() for p in sources(f"services/{a}")]
    bad = []
    for name, r in probe(names, fresh=False).items():
        area = name.split(".")[1]
        # the launcher's allowed imports (another area's config or pure checks) load that area's package
        # too; its glue modules would still show up by their own names
        others = sorted(
            m for m in r["modules"] if crosses(area, m) and not (area == LAUNCHER and m.count(".") == 1)
        )
        if others:
            bad.append(f"importing {name} brings in {', '.join(others)}")
    assert not bad, "\n".join(bad)


def test_the_cli_is_the_only_module_that_names_every_area():
    """services/cli.py imports command modules by name (importlib); nothing else in services/ outside an
    area's own folder imports an area."""
    loose = [p for p in (REPO / "services").glob("*.py") if p.name not in ("__init__.py", "cli.py")]
    assert not loose, f"modules outside an area: {loose}"
    names = [n for _, n in imported_names(REPO / "services" / "cli.py")]
    assert not [n for n in names if top(n) == "services"], "cli.py imports command modules by name only"


def test_the_node_runtime_imports_no_service():
    bad = [
        f"{p.relative_to(REPO)}:{line}: imports {name}"
        for p in sources("node")
        for line, name in imported_names(p)
        if top(name) in ("services", "models")
    ]
    assert not bad, "\n".join(bad)


# -- purity -------------------------------------------------------------------------------------------
def pure_modules() -> list[Path]:
    claimed = [p for pkg in ("services", "node", "models") for p in sources(pkg) if PURE.search(docstring(p))]
    return sorted({*LIBRARY, *claimed})


def test_the_purity_check_finds_the_modules_that_claim_it():
    names = {module_name(p) for p in pure_modules()}
    # a few that say so in their docstrings; if one stops saying so, this says which
    assert {"services.preprocess.frames", "services.inference.pairing", "services.safety.fields"} <= names


@pytest.mark.slow
def test_pure_modules_do_no_io_at_import():
    paths = pure_modules()
    names = [module_name(p) for p in paths]
    seen = probe(names, guard=True, prewarm=third_party_imports(paths), fresh=False)
    bad = []
    for p in paths:
        r = seen[module_name(p)]
        if r["io"] or r["error"]:
            bad.append(f"{module_name(p)}: {r['error'] or r['io'][0]}")
        if NO_ZENOH.search(docstring(p)) and "zenoh" in {top(m) for m in r["modules"]}:
            bad.append(f"{module_name(p)} says 'no Zenoh' but importing it brings zenoh in")
    assert not bad, "\n".join(bad)


def test_the_io_guard_catches_a_module_that_reads_a_file_at_import(tmp_path):
    """The guard itself: a module that opens a file at import is reported, one that does not is not."""
    (tmp_path / "reads_at_import.py").write_text("X = open(__file__).read()\n")
    (tmp_path / "reads_through_pathlib.py").write_text(
        "import pathlib\nX = pathlib.Path(__file__).read_text()\n"
    )
    (tmp_path / "reads_nothing.py").write_text("import json\nX = json.dumps([1])\n")
    names = ["reads_at_import", "reads_through_pathlib", "reads_nothing"]
    code = _PROBE.format(repo=str(tmp_path), modules=names, guard=True, prewarm=[])
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    result = json.loads(run.stdout.strip().splitlines()[-1])
    for name in names[:2]:
        assert result[name]["io"] and "OSError" in result[name]["error"], name
    assert not result["reads_nothing"]["io"] and not result["reads_nothing"]["error"]


def test_the_launcher_exception_is_narrow():
    assert not crosses("launcher", "services.inference.config")
    assert crosses("launcher", "services.inference.service") and crosses(
        "launcher", "services.safety.commands"
    )
    assert crosses("launcher", "services.inference") and crosses("recorder", "services.inference.config")
    assert not crosses("recorder", "services.recorder.sinks") and not crosses("recorder", "forksense.config")
