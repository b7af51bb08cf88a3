"""Shared fixtures: synthetic rigs and flights rendered once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

from rgbt.synthetic import generate_dataset, load_ground_truth, make_rig


@pytest.fixture
def one_torch_thread():
    """One torch thread, as in a DataLoader worker (and kind to the shared 2-core test machine)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def rig():
    """The default synthetic rig (seed 0): RGB 2400x1800, thermal 640x512."""
    return make_rig(seed=0)


@pytest.fixture(scope="session")
def flight_dir(tmp_path_factory) -> Path:
    """A rendered synthetic flight: 24 board pairs (1.2-2.6 m) and 4 facade scenes (20-40 m)."""
    out = tmp_path_factory.mktemp("flight")
    return generate_dataset(out, n_board=24, n_facade=4, seed=0, progress=False)


@pytest.fixture(scope="session")
def flight_truth(flight_dir):
    return load_ground_truth(flight_dir)
