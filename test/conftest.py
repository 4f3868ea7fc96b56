"""Shared fixtures: the default configuration and settings."""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: see vshp_ros/__init__.py

import pytest

from vshp_ros.config import Config


@pytest.fixture(scope="session")
def cfg() -> Config:
    return Config.load()


@pytest.fixture(scope="session")
def shared(cfg):
    return cfg.shared()
