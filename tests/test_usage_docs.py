"""Issue 6: every example in docs/usage.md runs: ```python blocks in order, and `$ shrs` lines."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from shrs.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "usage.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _blocks():
    return [(kind, body) for kind, body in FENCE.findall(DOC.read_text()) if kind in ("python", "console")]


def test_usage_doc_has_runnable_examples():
    kinds = [kind for kind, _ in _blocks()]
    assert kinds.count("python") >= 8 and kinds.count("console") >= 2


def test_usage_doc_examples_run(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "usage_doc"}
    for number, (kind, body) in enumerate(_blocks()):
        if kind == "python":
            exec(compile(body, f"{DOC.name} block {number}", "exec"), namespace)
            continue
        for line in body.splitlines():
            if line.startswith("$ shrs "):
                assert main(shlex.split(line[len("$ shrs "):])) == 0, line
