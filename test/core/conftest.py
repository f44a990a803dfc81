"""Shared fixtures of the core tests."""

from __future__ import annotations

import pytest
import torch
from core_scenes import Scene, translating_scene


@pytest.fixture
def scene() -> Scene:
    return translating_scene()


@pytest.fixture(autouse=True)
def _small_torch() -> None:
    torch.manual_seed(0)
