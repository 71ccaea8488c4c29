"""Shared fixtures: the repository root, the CLI binary (skips without it)."""

import os
import pathlib
import shutil

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture
def root():
    return ROOT


@pytest.fixture
def cli():
    """The kincal binary: $KINCAL_BIN, else target/release/kincal of this checkout."""
    b = os.environ.get("KINCAL_BIN") or str(ROOT / "target" / "release" / "kincal")
    if not os.path.exists(b):
        b = shutil.which("kincal")
    if not b:
        pytest.skip("no kincal binary (cargo build --release)")
    return b
