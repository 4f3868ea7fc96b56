"""Shared fixtures: the default configuration and settings."""

from __future__ import annotations

import pytest

from vshp_ros.config import Config


@pytest.fixture(scope="session")
def cfg() -> Config:
    return Config.load()


@pytest.fixture(scope="session")
def shared(cfg):
    return cfg.shared()
