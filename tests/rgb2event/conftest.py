"""Shared tiny fixtures (32x32, a small U-Net), built once per test session."""
from __future__ import annotations

import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
for p in (ROOT, os.path.join(ROOT, "experiments")):
    if p not in sys.path:
        sys.path.insert(0, p)


@pytest.fixture(scope="session")
def tiny_cfg():
    from configs import _rgb2event

    return _rgb2event.get("tiny")


@pytest.fixture(scope="session")
def train_data(tiny_cfg):
    from eventvla_jax.rgb2event import build_dataset, split_ids

    return build_dataset(tiny_cfg.data, split_ids(tiny_cfg.data)[0])


@pytest.fixture(scope="session")
def tiny_model(tiny_cfg):
    from eventvla_jax.rgb2event import new_simulator

    return new_simulator(tiny_cfg)
