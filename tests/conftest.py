"""Shared test setup: make ``factories`` importable from every test folder."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


@pytest.fixture(scope="session")
def training_chain(tmp_path_factory):
    """Tiny motion + storyboard shard folders built once by synth -> ingest -> storyboard: 30
    sequences give 120-frame clips with 2 in val (the paper's 80/5/15 split of 30 sequences)."""
    from factories import make_training_chain

    return make_training_chain(tmp_path_factory.mktemp("training_chain"), sequences=30)


@pytest.fixture(scope="session")
def interhuman_chain(tmp_path_factory):
    """The same from the generator's InterHuman format: two-person clips without objects (O = 0)."""
    from factories import make_training_chain

    return make_training_chain(tmp_path_factory.mktemp("interhuman_chain"), sequences=4, source="interhuman")


@pytest.fixture(scope="session")
def ground_truth_clips(tmp_path_factory):
    """120-frame built-in clips with storyboards, CORE4D and InterHuman formats, built once."""
    from factories import make_ground_truth_clips

    return make_ground_truth_clips(tmp_path_factory.mktemp("ground_truth_clips"), sequences=3)


@pytest.fixture
def one_torch_thread():
    """Run a test with one intra-op thread (the machine's cores are shared), then restore."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
