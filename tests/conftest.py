"""Shared test setup: make ``factories`` importable from every test folder."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


@pytest.fixture(scope="session")
def training_chain(tmp_path_factory):
    """Tiny motion + storyboard shard folders built once by synth -> ingest -> storyboard."""
    from factories import make_training_chain

    return make_training_chain(tmp_path_factory.mktemp("training_chain"))
