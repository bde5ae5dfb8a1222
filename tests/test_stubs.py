"""Issue 6: the hand-written stubs of shrs._core match the extension (mypy.stubtest)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import shrs


def test_core_stub_matches_the_extension():
    pytest.importorskip("mypy.stubtest")
    package = Path(shrs.__file__).parent
    assert (package / "py.typed").exists() and (package / "_core.pyi").exists()
    run = subprocess.run([sys.executable, "-m", "mypy.stubtest", "shrs._core"], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr


def test_stub_lists_every_core_function():
    stub = (Path(shrs.__file__).parent / "_core.pyi").read_text()
    for name in shrs._core.__all__:
        assert f"def {name}(" in stub or f"{name}: int" in stub, name
