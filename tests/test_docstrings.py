"""Every public function and class has a docstring that documents each of its parameters.

Uses numpydoc's validator (GL08: no docstring; PR01: a parameter not documented). A parameter
documented in an ``Attributes`` section (dataclasses) or in a grouped ``a, b : ...`` line counts.
"""
import importlib
import inspect
import pkgutil
import re

import pytest

numpydoc_validate = pytest.importorskip("numpydoc.validate")

PACKAGES = ("f16_env", "estimators", "agents", "benchmarks")


def public_objects():
    for package in PACKAGES:
        for info in pkgutil.iter_modules(importlib.import_module(package).__path__):
            name = f"{package}.{info.name}"
            module = importlib.import_module(name)
            for attr in getattr(module, "__all__", []):
                obj = getattr(module, attr)
                if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__ == name:
                    yield f"{name}.{attr}", obj


def documented_names(doc: str) -> set[str]:
    names = set()
    for line in doc.splitlines():
        match = re.match(r"^\s*([\*\w][\w\s,\*]*?)\s*(:|$)", line)
        if match:
            names.update(part.strip().lstrip("*") for part in match.group(1).split(","))
    return names


@pytest.mark.parametrize("qualname, obj", list(public_objects()), ids=lambda v: v if isinstance(v, str) else "")
def test_public_name_is_documented(qualname, obj):
    result = numpydoc_validate.validate(qualname)
    assert not [e for e in result["errors"] if e[0] == "GL08"], f"{qualname} has no docstring"
    undocumented = [e[1] for e in result["errors"] if e[0] == "PR01"]
    if undocumented:
        doc = inspect.getdoc(obj) or ""
        params = inspect.signature(obj).parameters
        skip = {"self", "cls"} | ({"args", "kwargs"} if getattr(obj, "_is_protocol", False) else set())
        missing = [p for p in params if p not in skip and p not in documented_names(doc)]
        assert not missing, f"{qualname}: parameters {missing} are not documented"
