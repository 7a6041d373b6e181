"""Every public module, class, function and method of the package has a docstring."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pyactuator


def public_objects():
    for info in pkgutil.walk_packages(pyactuator.__path__, "pyactuator."):
        if info.name.split(".")[-1].startswith("_"):
            continue
        mod = importlib.import_module(info.name)
        yield info.name, mod
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
                continue
            if inspect.isfunction(obj) or inspect.isclass(obj):
                yield f"{info.name}.{name}", obj
                if inspect.isclass(obj):
                    for meth_name, meth in vars(obj).items():
                        if meth_name.startswith("_") or not inspect.isfunction(meth):
                            continue
                        yield f"{info.name}.{name}.{meth_name}", meth


def test_every_public_object_is_documented():
    missing = [name for name, obj in public_objects() if not (inspect.getdoc(obj) or "").strip()]
    assert not missing, "no docstring: " + ", ".join(missing)
