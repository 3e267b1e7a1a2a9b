"""The controllers as objects: a loop written here flies them to evaluate()'s numbers, bit for bit."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from quadmppi.control.mppi import MPPIConfig
from quadmppi.control.quad import EXTENDED_MPPI
from quadmppi.control.tracker import TAIL_S, Controller, MPPITracker, PIDTracker, make_controller
from quadmppi.core.errors import ConfigError
from quadmppi.core.params import DT_CTRL
from quadmppi.core.state import DroneState
from quadmppi.evaluation.runner import eval_tasks, evaluate
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim import make_sim
from quadmppi.tasks.trajectories import stack_samples

MAX_S = 1.5


def _trajectories(n: int = 3) -> list:
    return [t.trajectory() for t in eval_tasks(n)]


def _start(trajectories: list) -> DroneState:
    first = stack_samples(trajectories, np.zeros(1))
    return DroneState.hover(first.pos[0], first.yaw[0])


def _own_loop(physics: str, ctrl: Controller, trajectories: list, end_s: np.ndarray) -> np.ndarray:
    """A user's loop: a simulator, the controller, one command per 48 Hz step; returns the states (S+1, E, 13).

    The controller sees what the drone's estimator gives (``observe``: with the realistic world's estimate noise).
    """
    sim = make_sim(physics, len(trajectories))
    state = sim.reset(_start(trajectories))
    ctrl.reset(state, trajectories, end_s)
    states = [state.as_array()]
    for k in range(int(np.ceil(end_s.max() / DT_CTRL))):
        rpm = ctrl.command(sim.observe(state), k * DT_CTRL)
        state = sim.step(rpm, ctrl.inner_loop)
        states.append(state.as_array())
    sim.close()
    return np.stack(states)


@pytest.mark.parametrize(("physics", "controller", "cfg"), [
    ("explicit", "pid", None),
    ("explicit", "mppi", replace(EXTENDED_MPPI, K=64)),
    ("explicit", "mppi", MPPIConfig(K=64)),
    ("realistic", "pid", None),
    ("realistic", "mppi", replace(EXTENDED_MPPI, K=64)),
])
def test_a_loop_written_here_flies_evaluates_numbers_bit_for_bit(physics: str, controller: str,
                                                                  cfg: MPPIConfig | None) -> None:
    trajectories = _trajectories()
    model = AnalyticalModel() if controller == "mppi" else None
    res = evaluate(physics, controller, trajectories, model=model, mppi_cfg=cfg, progress=False,
                   max_duration_s=MAX_S)
    end_s = np.minimum([tr.duration + TAIL_S for tr in trajectories], MAX_S)
    if controller == "pid":
        ctrl: Controller = PIDTracker(inner_hz=240.0 if physics == "realistic" else None)
    else:
        ctrl = MPPITracker(AnalyticalModel(), cfg)
    mine = _own_loop(physics, ctrl, trajectories, end_s)
    assert isinstance(ctrl, Controller)
    assert np.array_equal(mine, res.flight.states)


def test_an_mppi_tracker_resets_to_the_same_flight() -> None:
    trajectories = _trajectories(2)
    end_s = np.full(2, 0.5)
    ctrl = MPPITracker(AnalyticalModel(), replace(EXTENDED_MPPI, K=32))
    first = _own_loop("explicit", ctrl, trajectories, end_s)
    assert np.array_equal(_own_loop("explicit", ctrl, trajectories, end_s), first)
    assert len(ctrl.step_ms) == 24 and ctrl.nonfinite.tolist() == [0, 0]


def test_an_ended_or_crashed_episode_hovers_and_leaves_mppis_batch() -> None:
    trajectories = _trajectories(2)
    ctrl = MPPITracker(AnalyticalModel(), MPPIConfig(K=32, T=4))
    state = _start(trajectories)
    ctrl.reset(state, trajectories, end_s=[DT_CTRL, 1.0])
    ctrl.command(state, 0.0)
    rpm = ctrl.command(state, DT_CTRL)  # episode 0 ended at t = 1/48 s
    assert np.array_equal(rpm[0], np.full(4, ctrl.params.hover_rpm)) and ctrl.mppi.E == 1
    crashed = DroneState(state.pos, state.quat, state.vel, state.ang_vel, np.array([False, True]))
    assert np.array_equal(ctrl.command(crashed, 2 * DT_CTRL), np.tile(ctrl.params.hover_rpm, (2, 4)))


def test_the_controllers_name_what_is_wrong() -> None:
    trajectories = _trajectories(2)
    state = _start(trajectories)
    ctrl = PIDTracker()
    with pytest.raises(ConfigError, match="reset"):
        ctrl.command(state, 0.0)
    ctrl.reset(state, trajectories)
    with pytest.raises(ConfigError, match="control grid"):
        ctrl.command(state, 0.01)
    with pytest.raises(ConfigError, match="expects step 0"):
        ctrl.command(state, DT_CTRL)
    with pytest.raises(ConfigError, match="2 drones"):
        ctrl.reset(state, trajectories[:1])
    with pytest.raises(ConfigError, match="end_s"):
        ctrl.reset(state, trajectories, end_s=[1.0, -1.0])
    with pytest.raises(ConfigError, match="seeds has 1"):
        MPPITracker(AnalyticalModel(), MPPIConfig(K=32, T=4), seeds=[0]).reset(state, trajectories)
    with pytest.raises(ConfigError, match="unknown"):
        make_controller("lqr")
    with pytest.raises(ConfigError, match="needs a dynamics model"):
        make_controller("mppi")
    assert isinstance(make_controller("pid"), PIDTracker)


def test_the_pid_holds_the_last_reference_past_its_grid() -> None:
    trajectories = _trajectories(1)
    state = _start(trajectories)
    ctrl = PIDTracker()
    ctrl.reset(state, trajectories, end_s=2 * DT_CTRL)
    rpm = [ctrl.command(state, k * DT_CTRL) for k in range(6)]  # 2 steps past the grid's last sample
    assert all(r.shape == (1, 4) and np.isfinite(r).all() for r in rpm)


def test_the_readmes_own_loop_runs_as_written() -> None:
    from pathlib import Path

    text = (Path(__file__).parents[1] / "README.md").read_text()
    block = text[text.index("**Your own loop.**"):]
    code = block[block.index("```python\n") + 10:block.index("\n```", block.index("```python"))]
    trajectories = _trajectories(2)
    sim = make_sim("explicit", 2)
    env = {"state": sim.reset(_start(trajectories)), "trajectories": trajectories, "n_steps": 3,
           "my_simulator": lambda state, rpm: sim.step(rpm)}
    exec(code, env)  # noqa: S102 - the README's own example
    assert env["rpm"].shape == (2, 4) and sim.time == pytest.approx(3 * DT_CTRL)


def test_mppi_reads_its_own_estimate_only_where_the_models_compute_the_same() -> None:
    from quadmppi.control.tracker import same_physics
    from quadmppi.core.params import cf2x
    from quadmppi.models.history import MotorLagModel

    ref = AnalyticalModel(cf2x())
    assert same_physics(AnalyticalModel(), ref)
    assert not same_physics(AnalyticalModel(effects=("drag",)), ref)
    assert not same_physics(AnalyticalModel(replace(cf2x(), mass=0.03)), ref)
    assert not same_physics(MotorLagModel(), ref)
    ctrl = MPPITracker(AnalyticalModel(), replace(EXTENDED_MPPI, K=32))
    trajectories = _trajectories(1)
    ctrl.reset(_start(trajectories), trajectories)
    assert ctrl._shared
