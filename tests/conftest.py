import numpy as np
import pytest
import torch

from quadmppi.core.params import cf2x


@pytest.fixture(scope="session")
def params():
    return cf2x()


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)  # make test runs two pytest workers: one thread each
    yield


def rng(seed=0):
    return np.random.default_rng(seed)
