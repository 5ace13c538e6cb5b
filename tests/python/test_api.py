"""The package's surface: every public name is documented and the type stub matches it."""

import ast
import inspect
from collections.abc import Sequence
from pathlib import Path

import pmp


def doc_text(obj) -> str:
    """The docstring without pybind11's signature lines ("name(self: ...) -> ...")."""
    doc = inspect.getdoc(obj) or ""
    lines = [line for line in doc.splitlines()
             if not (line.split("(")[0].isidentifier() and ") ->" in line)]
    return "\n".join(lines).strip()


def public_members(cls):
    for name, member in inspect.getmembers(cls):
        if name.startswith("_") or name in ("args", "code", "with_traceback", "add_note"):
            continue
        if issubclass(cls, Sequence) and name in dir(Sequence):
            continue  # count() and index() of collections.abc
        if name in ("errno", "strerror", "filename", "filename2", "characters_written"):
            continue  # OSError's
        yield name, member


def test_every_public_name_is_documented():
    undocumented = []
    for name in pmp.__all__:
        obj = getattr(pmp, name)
        if name == "FORMAT_VERSION":
            continue
        if not doc_text(obj):
            undocumented.append(name)
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            for member, value in public_members(obj):
                if not doc_text(value):
                    undocumented.append(f"{name}.{member}")
    assert undocumented == []
    assert "GIL" in pmp.Dataset.read.__doc__ and "(stop - start, *stream.shape)" in (
        pmp.Dataset.read.__doc__)


def test_stub_matches_the_package():
    stub = Path(pmp.__file__).with_name("__init__.pyi")
    tree = ast.parse(stub.read_text())
    top = {n.name: n for n in tree.body if isinstance(n, (ast.ClassDef, ast.FunctionDef))}
    assert set(pmp.__all__) - {"FORMAT_VERSION"} <= set(top)
    for name, node in top.items():
        obj = getattr(pmp, name)
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.FunctionDef) and item.name not in ("__init__",):
                    assert hasattr(obj, item.name), f"stub has {name}.{item.name}"
                elif isinstance(item, ast.AnnAssign):
                    assert hasattr(obj, item.target.id) or name.endswith("Error"), (
                        f"stub has {name}.{item.target.id}")
            if not issubclass(obj, BaseException):
                stubbed = {i.name for i in node.body if isinstance(i, ast.FunctionDef)} | {
                    i.target.id for i in node.body if isinstance(i, ast.AnnAssign)}
                missing = {m for m, _ in public_members(obj)} - stubbed
                assert not missing, f"{name}: not in the stub: {sorted(missing)}"
