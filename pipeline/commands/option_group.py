"""Command-line options declared once, as the fields of a dataclass, and received as one typed object.

A command parameter annotated with a dataclass (``job: LabelFlags``) stands, on the command line, for
that dataclass's fields: each field is an option (its annotation an ``Annotated[..., typer.Option(...)]``,
its default the option's default) and the command receives them as one instance. typer reads a
command's options from its signature, so :func:`takes_options` gives the command a signature with the
fields in place of that parameter, and builds the instance from their values on each call. Two
commands that take the same dataclass (``label`` and ``fleet``) declare its options once.
"""

from __future__ import annotations

import dataclasses
import inspect
import typing
from collections.abc import Callable, Sequence
from typing import Any

Command = Callable[..., None]


def _is_group(annotation: object) -> bool:
    return isinstance(annotation, type) and dataclasses.is_dataclass(annotation)


def _field_default(field: dataclasses.Field[Any]) -> object:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return inspect.Parameter.empty


def group_parameters(group: type) -> list[inspect.Parameter]:
    """The fields of dataclass ``group`` as keyword parameters, annotations resolved (typer reads them)."""
    hints = typing.get_type_hints(group, include_extras=True)
    return [
        inspect.Parameter(
            f.name, inspect.Parameter.KEYWORD_ONLY, default=_field_default(f), annotation=hints[f.name]
        )
        for f in dataclasses.fields(group)
    ]


def _ordered(params: list[inspect.Parameter], order: Sequence[str]) -> list[inspect.Parameter]:
    names = [p.name for p in params]
    if sorted(names) != sorted(order):
        raise TypeError(f"order must name every option once: {sorted(set(names) ^ set(order))}")
    return sorted(params, key=lambda p: order.index(p.name))


def takes_options(order: Sequence[str] = ()) -> Callable[[Command], Command]:
    """Decorate a command whose dataclass-annotated parameters each stand for their fields' options.

    ``order``: every option's name, in the order ``--help`` lists them (default: the command's
    parameters, each group's fields in place of its parameter).
    """

    def decorate(command: Command) -> Command:
        signature = inspect.signature(command, eval_str=True)
        groups = {n: p.annotation for n, p in signature.parameters.items() if _is_group(p.annotation)}
        params: list[inspect.Parameter] = []
        for name, param in signature.parameters.items():
            if name in groups:
                params.extend(group_parameters(groups[name]))
            else:
                params.append(param.replace(kind=inspect.Parameter.KEYWORD_ONLY))
        if order:
            params = _ordered(params, order)

        def run(**values: Any) -> None:
            for name, group in groups.items():
                values[name] = group(**{f.name: values.pop(f.name) for f in dataclasses.fields(group)})
            command(**values)

        # no __wrapped__: get_type_hints would read run's annotations in the command's module
        for attr in ("__module__", "__name__", "__qualname__", "__doc__"):
            setattr(run, attr, getattr(command, attr))
        run.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]  # read by typer
        return run

    return decorate


def shared_fields(source: object, target: type) -> dict[str, Any]:
    """The values of dataclass instance ``source`` whose field names dataclass ``target`` also has."""
    names = {f.name for f in dataclasses.fields(target)}
    return {f.name: getattr(source, f.name) for f in dataclasses.fields(source) if f.name in names}  # type: ignore[arg-type]
