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


@pytest.fixture
def carried_and_built():
    """The function :func:`_carried_and_built` (a fixture, so test modules need not import this file)."""
    return _carried_and_built


def _carried_and_built(model, steps: int = 10, seed: int = 3):
    """MPPI (K 32, T 6) flies a `realistic-random` drone with ``model`` for ``steps`` steps from hover at 1 m.

    Returns the extra state MPPI carried at each step and ``augmented_states``' over the log of what it measured, each
    (steps, extra_dim): the model-history contract says they are equal.
    """
    from quadmppi.control import quad_mppi
    from quadmppi.control.mppi import MPPIConfig
    from quadmppi.core.state import DroneState
    from quadmppi.models.history import augmented_states
    from quadmppi.sim import make_sim
    from quadmppi.sim.rollout import fly

    mppi = quad_mppi(model, MPPIConfig(K=32, T=6, ess=None, sigma=0.02))
    ref = torch.zeros(1, 6, 12)
    ref[..., 2] = 1.0
    carried, seen = [], []

    def policy(k, state):
        seen.append(state.as_array().copy())
        u = mppi.command(state.as_array(), ref)
        carried.append(mppi.last_state[0, 13:].clone())
        return u

    sim = make_sim("realistic-random", 1, seed=seed)
    try:
        f = fly(sim, DroneState.hover(np.array([[0.0, 0.0, 1.0]])), policy, steps)
    finally:
        sim.close()
    built = augmented_states(model, torch.as_tensor(np.array(seen), dtype=torch.float32),
                             torch.as_tensor(f.rpm[:-1], dtype=torch.float32))
    return torch.stack(carried).numpy(), built[:, 0, 13:].numpy()
