"""The core names parameters, the apps name flags: core messages spell a parameter in backticks
(`` `checkpoint` ``, `` `method=classical` ``) and ``apps.flags.cli_text`` turns it into the flag."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from apps import cli
from apps.flags import cli_text, flag

CORE = Path(__file__).resolve().parents[1] / "ctrlc_core"
# the two places that write command lines on purpose: the command that gives a training config
# (for cards and provenance) and the card's "how to measure" line
COMMAND_WRITERS = {("train/config.py", "train_command"), ("model/card.py", "card_markdown")}
FLAG = re.compile(r"(^|[\s(])--[a-z]")


def test_cli_text_spells_parameters_as_flags():
    assert flag("backbone_weights") == "--backbone-weights" and flag("checkpoint") == "--checkpoint"
    assert cli_text("`method=network` needs `checkpoint=PATH`") == "--method network needs --checkpoint PATH"
    assert cli_text("no `checkpoint`: using the shipped weights") == "no --checkpoint: using the shipped weights"
    assert cli_text("`resume=out/run`: not a readable checkpoint") == "--resume out/run: not a readable checkpoint"
    assert cli_text("no parameter here (x = 1)") == "no parameter here (x = 1)"


def _strings_outside_docstrings(tree: ast.AST):
    """(innermost function name or None, text) of every string constant and f-string part that
    is not a docstring."""
    docstrings = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                docstrings.add(id(first.value))

    def walk(node, func):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            func = node.name
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            yield func, node.value
        for child in ast.iter_child_nodes(node):
            yield from walk(child, func)

    yield from walk(tree, None)


def test_no_core_message_names_a_flag():
    found = []
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE).as_posix()
        for func, text in _strings_outside_docstrings(ast.parse(path.read_text())):
            if FLAG.search(text) and (rel, func) not in COMMAND_WRITERS:
                found.append(f"{rel} ({func}): {text!r}")
    assert found == []


def test_the_cli_prints_the_flags(monkeypatch, capsys, tmp_path):
    from ctrlc_core.model import checkpoint as CK

    monkeypatch.setenv(CK.SHIPPED_ENV, "none")  # no shipped weights: --method network needs --checkpoint
    image = tmp_path / "x.png"
    import cv2
    import numpy as np

    cv2.imwrite(str(image), np.full((64, 64, 3), 128, np.uint8))
    assert cli.main(["calibrate", str(image), "--method", "network", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--method network needs --checkpoint PATH" in err and "`" not in err


def test_every_ctrlc_train_flag_says_what_it_does():
    import argparse

    parser = cli.build_parser()
    train = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices["train"]
    silent = [a.option_strings for a in train._actions if a.option_strings and not (a.help or "").strip()]
    assert silent == []
    from ctrlc_core.train.config import FIELD_HELP, TrainConfig
    import dataclasses

    assert set(FIELD_HELP) == {f.name for f in dataclasses.fields(TrainConfig)}
