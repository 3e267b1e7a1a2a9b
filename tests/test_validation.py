"""Tests of the shared config checks (quadmppi.core.validation.check_fields) and their use in the MPPI,
cost and PID configs: NaN/inf, bools and strings in number fields are rejected with the class, field
and value named."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from quadmppi.control import quad_mppi
from quadmppi.control.cost import TrackingCost, TrackingCostConfig
from quadmppi.control.mppi import MPPIConfig
from quadmppi.control.pid import PIDGains
from quadmppi.core.errors import ConfigError
from quadmppi.core.validation import check_fields
from quadmppi.models.analytical import AnalyticalModel

NAN, INF = float("nan"), float("inf")


# -- 1. the configs that use it --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("cls", "field", "value"),
    [
        (TrackingCostConfig, "crash_cost", NAN),
        (TrackingCostConfig, "crash_cost", INF),
        (TrackingCostConfig, "terminal_weight", NAN),
        (TrackingCostConfig, "terminal_weight", INF),
        (TrackingCostConfig, "crash_cost", "10000"),
        (TrackingCostConfig, "terminal_weight", True),
        (TrackingCostConfig, "q", (1.0,) * 11 + (NAN,)),
        (MPPIConfig, "lam", NAN),
        (MPPIConfig, "lam", INF),
        (MPPIConfig, "sigma", NAN),
        (MPPIConfig, "sigma", INF),
        (MPPIConfig, "sigma", "0.05"),
        (MPPIConfig, "sigma", (0.05, NAN, 0.05, 0.05)),
        (MPPIConfig, "sigma", True),
        (MPPIConfig, "ess", NAN),
        (MPPIConfig, "K", True),
        (MPPIConfig, "K", 64.0),
        (MPPIConfig, "seed", "0"),
        (PIDGains, "torque_clip", NAN),
        (PIDGains, "torque_clip", INF),
        (PIDGains, "torque_clip", True),
        (PIDGains, "p_pos", (0.4, INF, 1.25)),
        (PIDGains, "att_int_clip", "1500"),
    ],
    ids=lambda v: v.__name__ if isinstance(v, type) else repr(v),
)
def test_bad_number_fields_name_class_field_and_value(cls, field, value):
    with pytest.raises(ConfigError) as err:
        cls(**{field: value})
    msg = str(err.value)
    assert f"{cls.__name__}.{field}=" in msg, msg
    assert repr(value) in msg, msg


def test_nan_cost_settings_cannot_reach_the_controller():
    """The issue: crash_cost=nan used to pass ``x < 0`` and made every rollout cost NaN."""
    for kw in ({"crash_cost": NAN}, {"terminal_weight": INF}, {"q": "controlled", "crash_cost": -INF}):
        with pytest.raises(ConfigError, match=r"TrackingCostConfig\.(crash_cost|terminal_weight)"):
            quad_mppi(AnalyticalModel(), MPPIConfig(K=8, T=2, ess=None), **kw)
        with pytest.raises(ConfigError, match="TrackingCostConfig"):
            TrackingCost(**kw)


def test_good_values_pass_and_are_kept():
    cfg = MPPIConfig(K=np.int64(16), T=4, lam=2, ess=None, sigma=[0.05, 0.05, 0.1, 0.1], seed=3)
    assert cfg.lam == 2 and cfg.sigma == [0.05, 0.05, 0.1, 0.1]
    assert MPPIConfig(sigma=np.float32(0.1)).sigma == np.float32(0.1)
    assert TrackingCostConfig(q="hand-tuned", crash_cost=0, terminal_weight=0.0).crash_cost == 0
    assert PIDGains(p_pos=np.array([0.4, 0.4, 1.25])).p_pos == (0.4, 0.4, 1.25)


# -- 2. check_fields on its own ---------------------------------------------------------------------
@dataclass(frozen=True)
class Example:
    rate: float = 1.0
    clip: float | None = None
    shape: str | tuple[float, ...] = "round"
    triple: tuple[float, float, float] = (1.0, 2.0, 3.0)
    count: int = 3
    flag: bool = False
    name: str = "x"
    limit: float = math.inf

    def __post_init__(self) -> None:
        check_fields(self, allow_inf=("limit",))


@pytest.mark.parametrize(
    ("kw", "allowed"),
    [
        ({"rate": NAN}, "a finite number"),
        ({"rate": -INF}, "a finite number"),
        ({"rate": "1"}, "a finite number"),
        ({"rate": False}, "a finite number"),
        ({"clip": NAN}, "a finite number or None"),
        ({"shape": (1.0, NAN)}, "a string or a tuple of finite numbers"),
        ({"shape": 2.0}, "a string or a tuple of finite numbers"),
        ({"triple": [1.0, "2", 3.0]}, "a tuple of 3 finite numbers"),
        ({"triple": np.array([1.0, np.inf, 3.0])}, "a tuple of 3 finite numbers"),
        ({"count": 2.5}, "an integer"),
        ({"count": True}, "an integer"),
        ({"limit": NAN}, "a number other than NaN"),
    ],
)
def test_check_fields_says_what_is_allowed(kw, allowed):
    (field, value), = kw.items()
    with pytest.raises(ConfigError, match=rf"^Example\.{field}=") as err:
        Example(**kw)
    assert allowed in str(err.value), str(err.value)


def test_check_fields_leaves_other_fields_and_good_values_alone():
    Example(clip=0.5, shape=(1, 2), triple=[1, 2, 3], count=np.int32(4), limit=-math.inf, name=5, flag="yes")
    with pytest.raises(TypeError, match="allow_inf"):
        check_fields(Example(), allow_inf=("nope",))
    with pytest.raises(TypeError, match="dataclass"):
        check_fields(object())


@pytest.mark.parametrize("make", [
    lambda: __import__("quadmppi.data.dataset", fromlist=["x"]).DatasetConfig(exploration_noise=float("nan")),
    lambda: __import__("quadmppi.data.dataset", fromlist=["x"]).DatasetConfig(spacing=float("inf")),
    lambda: __import__("quadmppi.learning.training", fromlist=["x"]).TrainConfig(lr=float("nan")),
    lambda: __import__("quadmppi.learning.training", fromlist=["x"]).TrainConfig(weight_decay="0.1"),
    lambda: __import__("quadmppi.models.learned", fromlist=["x"]).MLPConfig(hidden=True),
    lambda: __import__("quadmppi.tasks.families", fromlist=["x"]).TaskSpec("line", float("nan"), 1.0, 1.0, 0.0),
])
def test_every_config_dataclass_refuses_nan_inf_and_wrong_types(make):
    with pytest.raises(ConfigError, match=r"\w+Config\.\w+=|TaskSpec\.\w+="):
        make()


def test_training_safety_cap_may_be_infinite():
    from quadmppi.learning.training import TrainConfig

    assert TrainConfig(max_seconds=float("inf")).max_seconds == float("inf")
