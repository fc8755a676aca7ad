"""The method registry: name -> "module:Class", imported only when a method is asked for.

A lazy table (rather than importing every method here) keeps `lprbench methods` working when a method's
optional dependency is missing or its module is broken: the listing then says why instead of failing.
Adding a method costs one line here and one file in methods/.
"""

from __future__ import annotations

import importlib
from typing import Any

from lprbench.errors import UnavailableError, UsageError, choices_message
from lprbench.methods.base import Method

METHODS: dict[str, str] = {
    "scancontext": "lprbench.methods.scancontext:ScanContext",
    "imlpr": "lprbench.methods.imlpr.method:ImLPR",
    "bevplace++": "lprbench.methods.bevplace:BEVPlacePP",
    "overlaptransformer": "lprbench.methods.overlaptransformer:OverlapTransformer",
    "salad": "lprbench.methods.vpr_heads:SALADHead",
    "boq": "lprbench.methods.vpr_heads:BoQHead",
    "minkloc3dv2": "lprbench.methods.minkloc3dv2:MinkLoc3Dv2",
}


def _check_name(name: str) -> str:
    if name not in METHODS:
        raise UsageError(choices_message("method", name, METHODS))
    return METHODS[name]


def _import(target: str) -> type[Method]:
    module_name, _, class_name = target.partition(":")
    module = importlib.import_module(module_name)
    return getattr(module, class_name)


def get_method(name: str) -> type[Method]:
    """The class of method `name`. Unknown name -> UsageError listing the valid ones; a module that cannot be
    imported -> UnavailableError saying why."""
    target = _check_name(name)
    try:
        return _import(target)
    except Exception as e:  # a missing optional dependency or module must become one clear message
        raise UnavailableError(f"method {name!r} cannot be loaded: {_reason(e)}") from None


def create_method(name: str, overrides: dict[str, str] | None = None, **config) -> Method:
    """An instance of method `name` whose config is the defaults, then `config` (typed values), then
    `overrides` (`key=value` strings from the CLI). A method that cannot run here -> UnavailableError."""
    cls = get_method(name)
    method_config = cls.Config.from_overrides(overrides, **config)
    available, reason = cls.availability(method_config)
    if not available:
        raise UnavailableError(f"method {name!r} cannot run here: {reason}")
    return cls(method_config)


def describe_method(name: str) -> dict[str, Any]:
    """One row of the listing: name, available, reason, and (when the class imports) its declared input and
    capabilities. Never raises for a registered name."""
    row: dict[str, Any] = {"name": name, "available": False, "reason": ""}
    try:
        cls = _import(_check_name(name))
    except Exception as e:
        row["reason"] = f"cannot be imported: {_reason(e)}"
        return row
    try:
        available, reason = cls.availability()
    except Exception as e:  # availability() must not raise; if it does, the listing still completes
        available, reason = False, f"availability check failed: {_reason(e)}"
    row.update(available=bool(available), reason=reason, input=cls.input, gpu=cls.gpu,
               trainable=cls.trainable, needs_weights=cls.needs_weights, paper=cls.paper)
    return row


def list_methods() -> list[dict[str, Any]]:
    """Every registered method, in registry order: `{"name", "available", "reason", "input", "gpu",
    "trainable", "needs_weights", "paper"}` (the last five only when the method's module imports)."""
    return [describe_method(name) for name in METHODS]


def _reason(e: BaseException) -> str:
    if isinstance(e, ModuleNotFoundError) and e.name:
        return f"module {e.name!r} is not installed or not present"
    return f"{type(e).__name__}: {e}"
