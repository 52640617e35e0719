"""The layering rule: ``controllers`` is pure and never imports ``server`` (overview.md)."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "controllers"


def imported_modules(path: pathlib.Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_controllers_never_import_server_or_do_io_libraries():
    files = sorted(ROOT.rglob("*.py"))
    assert len(files) > 10  # the walk found the package
    offenders = {
        str(f.relative_to(ROOT)): sorted(
            m for m in imported_modules(f) if m.split(".")[0] in {"server", "serial", "fastapi"}
        )
        for f in files
    }
    assert {f: m for f, m in offenders.items() if m} == {}
