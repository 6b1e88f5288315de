"""The rooms of the project and which way imports run between them (read from the source with ast).

Contracts (agent.types, ports, errors, config_files) import nothing else of the project; the
models import only the contracts; the method adds the models; the runtime adds the method and
the wire schema; offline tools add the runtime. Drivers see the contracts (and the emulator the
models) only. The composition roots (agent.cli, agent.commands, agent.bench) import anything and
are imported by nothing but each other. Optional extras (matplotlib) are imported only by the
module they are for.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

CONTRACTS = {"agent", "agent.types", "agent.ports", "agent.errors", "agent.config_files"}
ROOTS = ("agent.cli", "agent.__main__", "agent.commands", "agent.bench")

# Room → the rooms it may import from (its own always allowed).
ALLOWED = {
    "contracts": {"contracts"},
    "agent.models": {"contracts"},
    "agent.method": {"contracts", "agent.models"},
    "agent.runtime": {"contracts", "agent.models", "agent.method", "firmware_proto"},
    "agent.offline": {"contracts", "agent.models", "agent.method", "agent.runtime"},
    "drivers": {"contracts", "firmware_proto"},
    "drivers.emulator": {"contracts", "agent.models", "drivers", "firmware_proto"},
    "firmware_proto": set(),
    "roots": {"contracts", "agent.models", "agent.method", "agent.runtime", "agent.offline", "drivers",
              "drivers.emulator", "firmware_proto"},
}
# Standard-library modules that mean files, processes, sockets or clocks: none in the method.
IO_MODULES = {"os", "pathlib", "time", "sqlite3", "socket", "serial", "subprocess", "threading", "yaml",
              "pymavlink", "shutil", "tempfile", "io", "select", "datetime"}


def room(module: str) -> str | None:
    """The room a dotted module name belongs to; None outside the project."""
    if module in CONTRACTS:
        return "contracts"
    if module.startswith(ROOTS):
        return "roots"
    for name in ("agent.models", "agent.method", "agent.runtime", "agent.offline", "drivers.emulator"):
        if module == name or module.startswith(name + "."):
            return name
    top = module.split(".")[0]
    if top in ("drivers", "firmware_proto"):
        return top
    if top == "agent":
        raise AssertionError(f"{module} belongs to no room: add it to one")
    return None


def project_modules() -> list[tuple[str, Path]]:
    out = []
    for top in ("agent", "drivers", "firmware_proto"):
        for path in sorted((REPO / top).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out.append((name, path))
    return out


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) of every import in a file, at any depth (also inside functions)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            # `from agent import x` may name a module (x) or a name of agent/__init__.
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def resolve(imported: str) -> str:
    """`from pkg import name` gives pkg.name: keep it when it is a module, else the package."""
    path = REPO.joinpath(*imported.split("."))
    if path.with_suffix(".py").exists() or (path / "__init__.py").exists():
        return imported
    return imported.rsplit(".", 1)[0]


MODULES = project_modules()


@pytest.mark.parametrize(("module", "path"), MODULES, ids=[m for m, _ in MODULES])
def test_imports_run_one_way(module: str, path: Path) -> None:
    own = room(module)
    allowed = ALLOWED[own] | {own}
    wrong = []
    for line, imported in imports(path):
        target = room(resolve(imported))
        if target is not None and target not in allowed:
            wrong.append(f"{path.relative_to(REPO)}:{line}: imports {imported} ({target}); {own} may import "
                         f"only {', '.join(sorted(allowed))}")
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize(("module", "path"), [(m, p) for m, p in MODULES if room(m) == "agent.method"],
                         ids=[m for m, _ in MODULES if room(m) == "agent.method"])
def test_the_method_touches_no_file_port_or_clock(module: str, path: Path) -> None:
    wrong = [f"{path.relative_to(REPO)}:{line}: imports {name}" for line, name in imports(path)
             if name.split(".")[0] in IO_MODULES]
    assert not wrong, "\n".join(wrong)


# Optional extras (pyproject.toml) → the only modules that may import them: the agent's runtime,
# the method, the models and the drivers run without them.
EXTRAS = {"matplotlib": {"agent.offline.plots"}}


def test_optional_extras_stay_in_their_modules() -> None:
    wrong = [f"{path.relative_to(REPO)}:{line}: imports {name} (extra; allowed only in "
             f"{', '.join(sorted(EXTRAS[name.split('.')[0]]))})"
             for module, path in MODULES for line, name in imports(path)
             if name.split(".")[0] in EXTRAS and module not in EXTRAS[name.split(".")[0]]]
    assert not wrong, "\n".join(wrong)
    assert any(name.startswith("matplotlib") for _, name in imports(REPO / "agent/offline/plots.py"))


def test_every_subpackage_says_what_lives_there() -> None:
    for init in sorted((REPO / "agent").glob("*/__init__.py")) + sorted((REPO / "drivers").rglob("__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text(encoding="utf-8")))
        assert doc and len(doc.split()) >= 12, f"{init.relative_to(REPO)} needs a docstring saying what lives there"


def test_the_checker_names_a_wrong_import(tmp_path: Path) -> None:
    bad = tmp_path / "bad.py"
    bad.write_text("import os\n\ndef f():\n    from agent.runtime.loop import AgentLoop\n")
    assert (4, "agent.runtime.loop.AgentLoop") in imports(bad)
    assert room(resolve("agent.runtime.loop.AgentLoop")) == "agent.runtime"
    assert room(resolve("agent.__version__")) == "contracts"
    assert "agent.runtime" not in ALLOWED["drivers"] | ALLOWED["drivers.emulator"]
