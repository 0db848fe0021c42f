"""Shared fixtures: small master-layout LeRobotDatasets written into temp folders.

The datasets follow :mod:`uaf_mini.layout` exactly (six cameras, 110-D state,
30-D action) at a tiny image size, so tests of the masking loader and of
training run in seconds without the simulator.
"""

from __future__ import annotations

import pytest
import torch

from uaf_mini.dataset.synthetic import make_synthetic_master_dataset

TINY_IMAGE = (24, 32)
FPS = 10


@pytest.fixture(scope="session", autouse=True)
def _one_torch_thread():
    """Run tests on one torch thread: the CPU is shared, and OpenMP spinning on
    an oversubscribed machine makes two threads slower than one."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="session")
def master_dataset(tmp_path_factory):
    """Six episodes of 16 frames, PNG images of 24x32."""
    root = tmp_path_factory.mktemp("master") / "master"
    return make_synthetic_master_dataset(
        root, n_episodes=6, frames_per_episode=16, image_size=TINY_IMAGE, fps=FPS, seed=1
    )


@pytest.fixture(scope="session")
def overfit_dataset(tmp_path_factory):
    """One episode of 16 frames, for overfitting."""
    root = tmp_path_factory.mktemp("overfit") / "overfit"
    return make_synthetic_master_dataset(
        root, n_episodes=1, frames_per_episode=16, image_size=TINY_IMAGE, fps=FPS, seed=2
    )
