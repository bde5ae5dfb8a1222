"""Issue 6: every public function has a numpydoc docstring (Parameters, and Returns unless it returns None)."""

from __future__ import annotations

import inspect
import re

import shrs
import shrs.batch
import shrs.coverage
import shrs.interop
import shrs.plot

MODULES = [shrs, shrs.batch, shrs.interop, shrs.coverage, shrs.plot]


def _public_callables():
    seen = set()
    for module in MODULES:
        for name in getattr(module, "__all__", [n for n in dir(module) if not n.startswith("_")]):
            obj = getattr(module, name, None)
            home = getattr(obj, "__module__", "") or ""
            if obj is None or id(obj) in seen or home.split(".")[0] != "shrs":
                continue
            if module is not shrs and home != module.__name__:
                continue  # imported from elsewhere; checked where it lives
            seen.add(id(obj))
            if inspect.isclass(obj) and not issubclass(obj, BaseException):
                for member, value in vars(obj).items():
                    function = getattr(value, "__func__", value)
                    if not member.startswith("_") and inspect.isfunction(function):
                        yield f"{module.__name__}.{name}.{member}", function
            elif inspect.isfunction(obj):
                yield f"{module.__name__}.{name}", obj


def test_public_functions_have_numpydoc_sections():
    missing = []
    for name, function in _public_callables():
        doc = inspect.getdoc(function) or ""
        signature = inspect.signature(function)
        parameters = [p for p in signature.parameters if p not in ("self", "cls")]
        if parameters and "Parameters\n----------" not in doc:
            missing.append(f"{name}: Parameters")
        returns_none = signature.return_annotation in (None, "None")
        if not returns_none and not re.search(r"^(Returns|Yields)\n-{5,}$", doc, re.M):
            missing.append(f"{name}: Returns")
    assert not missing, "\n".join(missing)
