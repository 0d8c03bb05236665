"""The house's arrows (shared/DESIGN.md, app/*/__init__.py): which package may import which,
read from every import statement in the source, lazy ones inside functions included."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = ("app", "robot", "sim_backend", "learning", "console", "strict_toml")

# app's rooms, lowest first: a room imports only those before it (and app.events, app.colours)
ROOMS = ("app.domains", "app.storage", "app.training", "app.session", "app.experiments")
ABOVE = {room: ROOMS[i + 1 :] + ("app.commands",) for i, room in enumerate(ROOMS)}
CONTRACT = ("robot", "sim_backend", "learning", "console", *ROOMS, "app.commands")
# package (or app room) -> the packages and rooms of ours it must never import
FORBIDDEN = {
    "strict_toml": ("robot", "sim_backend", "learning", "app", "console"),  # a library of ours
    "learning": ("robot", "sim_backend", "app", "console"),
    "robot": ("sim_backend", "learning", "app", "console"),
    "sim_backend": ("learning", "app", "console"),
    "console": ("robot", "sim_backend", "learning", *ROOMS, "app.commands"),
    "app.colours": (*CONTRACT, "app.events"),
    "app.events": CONTRACT,
    **ABOVE,
}


def _module(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    return {name for name in out if name.split(".")[0] in OURS}


def _under(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


SOURCES = sorted(p for pkg in OURS for p in (ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_arrows(path):
    module = _module(path)
    rules = [bad for owner, bad in FORBIDDEN.items() if _under(module, owner)]
    wrong = sorted(name for name in _imports(path) for bad in rules for b in bad if _under(name, b))
    assert not wrong, f"{module} imports {wrong}"


def test_the_scan_sees_lazy_imports(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from app.training import stage\n")
    assert "app.training.stage" in _imports(source)
