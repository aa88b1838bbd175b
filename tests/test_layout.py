"""The library's modules take no private name of one another.

What one module needs of another is public, named and documented. ruff's
PLC2701 exempts imports within one package and never sees an attribute such as
``laws._direction``, and SLF001 is silenced per file while those files are
rewritten, so this test reads every module of ``mass_net``, ``haptics`` and
``planning`` and fails on:

* ``from X import _name`` (or ``import X._module``) where ``X`` is another
  module of the library;
* ``module._name`` where ``module`` is bound, by an import, to another module
  of the library (``self._x``, ``cls._x`` and other objects are not modules).

Dunder names (``__version__``) are public. A module's own names are its own.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("mass_net", "haptics", "planning")

# (file, private name) pairs allowed to cross a module line: none. An entry added here must be a current use
# (the test fails on a stale one), so that an exception goes the moment its use does.
ALLOWED: set[tuple[str, str]] = set()


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_library_module(dotted: str, root: Path) -> bool:
    """Whether ``dotted`` names a module or package of the library (a file under ``root``)."""
    if dotted.split(".")[0] not in PACKAGES:
        return False
    base = root.joinpath(*dotted.split("."))
    return base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()


def _absolute(node: ast.ImportFrom, own: str, is_package: bool) -> str:
    """The absolute module of a ``from ... import``, relative levels resolved against the module ``own``."""
    if not node.level:
        return node.module or ""
    base = own.split(".")
    base = base[: len(base) - node.level + (1 if is_package else 0)]
    return ".".join(base + ([node.module] if node.module else []))


def _private_module_part(dotted: str) -> str | None:
    """The first private component of a library module path (``mass_net._dataclass``), if any."""
    return next((part for part in dotted.split(".")[1:] if _is_private(part)), None)


def _dotted(node: ast.expr) -> list[str] | None:
    """``a.b.c`` as ``["a", "b", "c"]``; ``None`` for anything but names and attributes."""
    if isinstance(node, ast.Name):
        return [node.id]
    if isinstance(node, ast.Attribute):
        head = _dotted(node.value)
        return None if head is None else [*head, node.attr]
    return None


def private_uses(path: Path, root: Path = ROOT) -> list[tuple[str, int]]:
    """``(private name, line)`` of each use, in the module at ``path``, of another library module's private name.

    ``root``: the folder holding the packages (the repository root).
    """
    own = _module_name(path, root)
    is_package = path.name == "__init__.py"
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    modules = {}  # local name -> library module it is bound to by an import (any scope: a conservative reading)
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if not _is_library_module(alias.name, root):
                    continue
                private = _private_module_part(alias.name)
                if private and alias.name != own:
                    found.append((private, node.lineno))
                if alias.asname:
                    modules[alias.asname] = alias.name
                else:
                    modules[alias.name.split(".")[0]] = alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, own, is_package)
            if not _is_library_module(source, root) or source == own:
                continue
            private = _private_module_part(source)
            if private:
                found.append((private, node.lineno))
            for alias in node.names:
                if _is_private(alias.name):
                    found.append((alias.name, node.lineno))
                elif _is_library_module(f"{source}.{alias.name}", root):
                    modules[alias.asname or alias.name] = f"{source}.{alias.name}"
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _is_private(node.attr)):
            continue
        chain = _dotted(node.value)
        if chain is None or chain[0] not in modules:
            continue
        target = ".".join([modules[chain[0]], *chain[1:]])
        if _is_library_module(target, root) and target != own:
            found.append((node.attr, node.lineno))
    return found


def _library_files():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


def test_no_module_takes_a_private_name_of_another():
    uses = {}
    for path in _library_files():
        for name, line in private_uses(path):
            uses.setdefault((path.relative_to(ROOT).as_posix(), name), []).append(line)
    new = {key: lines for key, lines in uses.items() if key not in ALLOWED}
    assert not new, f"private names of other modules taken (file, name): lines {new}; make them public instead"
    stale = ALLOWED - uses.keys()
    assert not stale, f"allowlist entries no longer used, remove them from ALLOWED: {sorted(stale)}"


def test_the_checker_sees_each_form(tmp_path):
    """Each forbidden form is found, and the allowed ones are not (a module written in a scratch library)."""
    package = tmp_path / "planning"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "other.py").write_text("_hidden = 1\n")
    (package / "_private.py").write_text("")
    source = """
from planning.other import _hidden
from .other import _hidden as again
from planning import _private
import planning.other
import planning.other as other_alias
from planning import other
import planning._private as p
x = other._hidden + other_alias._hidden + planning.other._hidden
y = self._ok + cls._ok + other.__name__ + _own + json._private
"""
    (package / "user.py").write_text(source)
    found = sorted(private_uses(package / "user.py", tmp_path))
    assert found == sorted([("_hidden", 2), ("_hidden", 3), ("_private", 4), ("_private", 8)] + [("_hidden", 9)] * 3), (
        found
    )
