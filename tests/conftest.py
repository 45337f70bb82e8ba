"""Shared test fixtures and robot generators."""

from __future__ import annotations

import pytest

from allocator import load_robot


@pytest.fixture(scope="session")
def paper_robot():
    return load_robot("paper-4pcw")
