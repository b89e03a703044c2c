"""The registry of methods: the built-in ones (:data:`METHODS`) and those of the entry-point group
:data:`METHOD_GROUP`, by name (:func:`available_methods`)."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from chore_eval.common.plugins import group_entry_points
from chore_eval.methods.mocap import BodyModelOptions, add_body_model_arguments, run_mocap
from chore_eval.methods.spec import MethodSpec

__all__ = ["METHOD_GROUP", "METHODS", "add_method_arguments", "available_methods", "method_options",
           "parse_method_options"]

#: The entry-point group methods are registered in.
METHOD_GROUP = "chore_eval.methods"

#: The built-in methods (``mocap``); the others come from the ``chore_eval.methods`` entry points.
METHODS: dict[str, MethodSpec] = {
    "mocap": MethodSpec(run=run_mocap, help="FrankMocap human only (the paper's Table 2 baseline)",
                        add_arguments=add_body_model_arguments, make_options=BodyModelOptions.from_args),
}


@functools.cache
def available_methods() -> dict[str, MethodSpec]:
    """Name → spec of the built-in methods (:data:`METHODS`) and of every entry point in
    :data:`METHOD_GROUP`, in that order (cached per process). An entry that fails to load, or names
    neither a :class:`MethodSpec` nor a function, is left out with a warning on stderr."""
    methods = dict(METHODS)
    for ep in group_entry_points(METHOD_GROUP):
        if ep.name in methods:
            continue
        try:
            spec = ep.load()
        except Exception as exc:  # a broken plugin must not take the other methods down
            print(f"chore-eval: warning: method {ep.name!r} ({ep.value}) failed to load: "
                  f"{type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        if not isinstance(spec, MethodSpec):
            if not callable(spec):
                print(f"chore-eval: warning: method {ep.name!r} ({ep.value}) is neither a MethodSpec nor "
                      "a function", file=sys.stderr)
                continue
            spec = MethodSpec(run=spec)
        methods[ep.name] = spec
    return methods


def add_method_arguments(parser: argparse.ArgumentParser, methods: dict[str, MethodSpec]) -> None:
    """The methods' own options on ``parser``: one group per ``add_arguments`` function ("options of
    NAME, NAME" for the methods that share it), in the order of ``methods``."""
    seen: set[Any] = set()
    for spec in methods.values():
        if spec.add_arguments is not None and spec.add_arguments not in seen:
            owners = ", ".join(n for n, m in methods.items() if m.add_arguments is spec.add_arguments)
            group = parser.add_argument_group(f"options of {owners}")
            spec.add_arguments(group)
            seen.add(spec.add_arguments)


def method_options(name: str, args: argparse.Namespace) -> Any:
    """The typed options record of method ``name`` from the parsed options of
    :func:`add_method_arguments` (its ``make_options(args)``; None for a method without options)."""
    spec = available_methods()[name]
    return spec.make_options(args) if spec.make_options is not None else None


class _OptionsParser(argparse.ArgumentParser):
    """A parser of options a program wrote (not a user): its errors are ValueErrors, not an exit."""

    def error(self, message: str) -> NoReturn:
        raise ValueError(f"{self.prog}: {message}")


def parse_method_options(name: str, argv: Sequence[str]) -> Any:
    """The typed options record of method ``name`` from method options written as ``chore-eval run``
    takes them (``argv``, e.g. ``["--chore-profile", "fast", "--chore-no-contact"]``; every method's
    options are known, another method's are ignored as there): the record ``chore-eval run`` builds
    from the same options (None for a method without options). ValueError for an unknown method, an
    option no method has or a bad value."""
    methods = available_methods()
    if name not in methods:
        raise ValueError(f"unknown method {name!r}; available: {', '.join(sorted(methods))}")
    parser = _OptionsParser(prog=f"chore-eval run --method {name}", add_help=False)
    add_method_arguments(parser, methods)
    return method_options(name, parser.parse_args(list(argv)))
