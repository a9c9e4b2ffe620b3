"""Fixtures for the reliability tests. The fault campaign is the ``faultlab`` package at the
repository root (imported normally: pytest puts the root on ``sys.path``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tools import fuzz

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def fuzz_tool():
    return fuzz
