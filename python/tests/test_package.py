"""The package as installed: its version, its stub covering every public name, a docstring on
every public object, the marker that says it is typed."""
import ast
import inspect
import re
from pathlib import Path

import dha

ROOT = Path(__file__).resolve().parents[2]


def test_the_version_is_the_crates():
    cargo = (ROOT / "Cargo.toml").read_text()
    version = re.search(r'\[workspace\.package\]\s+version = "([^"]+)"', cargo).group(1)
    assert dha.__version__ == version


def stub_names():
    stub = Path(dha.__file__).with_name("__init__.pyi")
    tree = ast.parse(stub.read_text())
    names = set()
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(t.id for t in targets if isinstance(t, ast.Name))
    return names, tree


def test_the_stub_covers_every_public_name_and_member():
    names, tree = stub_names()
    assert set(dha.__all__) <= names, set(dha.__all__) - names
    assert Path(dha.__file__).with_name("py.typed").exists()
    classes = {n.name: n for n in tree.body if isinstance(n, ast.ClassDef)}
    for name in dha.__all__:
        obj = getattr(dha, name)
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            stubbed = {m.name for m in classes[name].body if isinstance(m, ast.FunctionDef)}
            stubbed |= {m.target.id for m in classes[name].body if isinstance(m, ast.AnnAssign)}
            public = {m for m in dir(obj) if not m.startswith("_")}
            assert public <= stubbed, f"{name}: {public - stubbed} not in the stub"


def test_every_public_object_has_a_docstring():
    missing = []
    for name in dha.__all__:
        obj = getattr(dha, name)
        if name == "__version__":
            continue
        if not (obj.__doc__ or "").strip():
            missing.append(name)
        if inspect.isclass(obj) and not issubclass(obj, BaseException):
            for m in dir(obj):
                if m.startswith("_"):
                    continue
                member = getattr(obj, m)
                if not (getattr(member, "__doc__", None) or "").strip():
                    missing.append(f"{name}.{m}")
    assert not missing, missing
