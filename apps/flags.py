"""Core messages name parameters, never flags: a parameter in backticks, alone (`` `checkpoint` ``)
or with its value (`` `method=classical` ``, `` `resume=PATH` ``). :func:`cli_text` spells them the
way the command line takes them (``--checkpoint``, ``--method classical``, ``--resume PATH``)
before an app prints the message."""

from __future__ import annotations

import re

_PARAMETER = re.compile(r"`([A-Za-z_][A-Za-z0-9_.]*)(?:=([^`]*))?`")


def flag(name: str) -> str:
    """A parameter's flag: ``backbone_weights`` -> ``--backbone-weights``."""
    return "--" + name.replace("_", "-")


def cli_text(message: object) -> str:
    """``message`` with every `` `name` `` / `` `name=value` `` spelled as the flag and its value."""
    return _PARAMETER.sub(lambda m: flag(m[1]) + (f" {m[2]}" if m[2] is not None else ""), str(message))


__all__ = ["cli_text", "flag"]
