"""Shared tiny fixtures (32x32, a small U-Net), built once per test session."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def tiny_cfg():
    import configs

    return configs.get("tiny", "rgb2event")


@pytest.fixture(scope="session")
def train_data(tiny_cfg):
    from eventvla_jax.rgb2event import build_dataset, split_ids

    return build_dataset(tiny_cfg.data, split_ids(tiny_cfg.data)[0])


@pytest.fixture(scope="session")
def tiny_model(tiny_cfg):
    from eventvla_jax.rgb2event import new_simulator

    return new_simulator(tiny_cfg)
