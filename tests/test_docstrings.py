"""Every public name has a docstring (what the API reference in docs/api is built from)."""
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import torch_acs

ROOT = Path(__file__).resolve().parents[1]

#: Public names still without a docstring, in files other sessions own. Strict:
#: once one is documented its entry must go (the test then XPASSes and fails).
KNOWN_MISSING = set()


def _subpackages():
    return [m.name for m in pkgutil.iter_modules(torch_acs.__path__) if m.ispkg]


def _public_objects():
    """``(qualified name, object)`` of every class and function in a subpackage's ``__all__``
    (constants cannot carry a docstring of their own; their module documents them)."""
    out = []
    for sub in _subpackages() + ["nn.functional"]:
        module = importlib.import_module(f"torch_acs.{sub}")
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if inspect.isclass(obj) or inspect.isroutine(obj) or inspect.ismodule(obj):
                out.append((f"torch_acs.{sub}.{name}", obj))
    return out


PUBLIC = _public_objects()


def _params(objs):
    return [pytest.param(obj, id=name, marks=pytest.mark.xfail(
                strict=True, reason="no docstring yet (owned by another session)"))
            if name in KNOWN_MISSING else pytest.param(obj, id=name) for name, obj in objs]


def test_public_names_found():
    names = {name for name, _ in PUBLIC}
    assert "torch_acs.nn.ACSChebConv" in names and "torch_acs.transforms.ALBOTransform" in names
    assert KNOWN_MISSING <= names, "a known-missing name is no longer public: drop it"


@pytest.mark.parametrize("obj", _params(PUBLIC))
def test_public_name_has_docstring(obj):
    doc = obj.__doc__  # its own: inspect.getdoc would inherit a base class's
    assert doc and doc.strip(), f"{obj!r} has no docstring"


@pytest.mark.parametrize("sub", _subpackages() + ["nn.functional"])
def test_subpackage_has_module_docstring_and_is_in_the_api_reference(sub):
    index = (ROOT / "docs" / "api" / "index.rst").read_text()
    assert f".. automodule:: torch_acs.{sub}\n" in index, f"docs/api/index.rst misses {sub}"
    module = importlib.import_module(f"torch_acs.{sub}")
    assert (module.__doc__ or "").strip(), f"torch_acs.{sub} has no module docstring"


def _documented_parameters(obj):
    return [p for p in inspect.signature(obj).parameters.values()
            if p.name not in ("self", "cls") and p.kind not in (p.VAR_POSITIONAL,)]


OWN = [("ACSChebConv", torch_acs.nn.ACSChebConv), ("ACSChebConv.forward",
       torch_acs.nn.ACSChebConv.forward), ("ALBOTransform", torch_acs.transforms.ALBOTransform),
       ("ALBOTransform.forward", torch_acs.transforms.ALBOTransform.forward)] + [
    (name, obj) for name, obj in PUBLIC if name.startswith("torch_acs.nn.functional.")]


@pytest.mark.parametrize("obj", [pytest.param(o, id=n) for n, o in OWN])
def test_layer_and_transform_document_every_argument(obj):
    """In this package's own layer, transform and filter every argument is in ``Args:``."""
    doc = inspect.cleandoc(obj.__doc__ or "")
    params = _documented_parameters(obj)
    if not params:
        return
    assert re.search(r"^Args:$", doc, re.M), f"{obj.__qualname__} has no Args section"
    args = doc.split("Args:", 1)[1]
    for p in params:
        name = "**kwargs" if p.kind == p.VAR_KEYWORD else p.name
        assert re.search(rf"^\s+{re.escape(name)}\b", args, re.M), \
            f"{obj.__qualname__}: argument {name!r} is not documented"
