"""Fixtures for the raycast tests: the lab instrument with and without galvos, and the
automotive preset's config and instrument (one thread)."""

from __future__ import annotations

import pytest

from spadscan.build import instrument_from_config
from spadscan.config import load_config, resolve_config


def _lab_config(*sets: str):
    return resolve_config(load_config("lab", None, list(sets)))


@pytest.fixture(scope="session")
def lab_config():
    """Factory: the lab preset with ``--set`` overrides."""
    return _lab_config


@pytest.fixture(scope="session")
def bare_config():
    return _lab_config("galvo.enabled=false")


@pytest.fixture(scope="session")
def galvo_config():
    return _lab_config()


@pytest.fixture(scope="session")
def bare_instrument(bare_config):
    return instrument_from_config(bare_config)


@pytest.fixture(scope="session")
def galvo_instrument(galvo_config):
    return instrument_from_config(galvo_config)


@pytest.fixture(scope="module")
def automotive():
    """The automotive preset (one thread) and its instrument, one per test module."""
    config = resolve_config(load_config("automotive", None, ["numerics.threads=1"]))
    return config, instrument_from_config(config)
