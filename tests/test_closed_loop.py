"""Notebook 06's driver (quadmppi.evaluation.closed_loop): MPPI's models by row and the pairing with the firmware PID.

The whole study runs in `make smoke`; here its parts that decide what a row means.
"""

import numpy as np
import pandas as pd
import pytest
import torch

from quadmppi.core.params import cf2x
from quadmppi.evaluation.closed_loop import SIM_RESIDUAL, calibrated_params, mppi_models, paired_with_pid
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.sim.nanobench import CALIBRATED


def test_the_network_trained_in_nanobench_flies_over_the_nominal_cf2x():
    net = AnalyticalModel(params=cf2x())  # any DynamicsModel stands in for notebook 02's network
    rows = mppi_models(dict(CALIBRATED), None, net)
    assert list(rows) == ["mppi-analytical", "mppi-calibrated", SIM_RESIDUAL]
    model, params = rows[SIM_RESIDUAL]
    assert model is net and params == cf2x()
    # the calibrated row's drone: kf scaled by the factor and the sag at 3.45 V of 3.7 V, (3.45/3.7)^(2β)
    kf_ratio = rows["mppi-calibrated"][1].kf / cf2x().kf
    sag = (3.45 / 3.7) ** (2 * CALIBRATED["speed_exponent"])
    assert kf_ratio == pytest.approx(CALIBRATED["kf_factor"] * sag, rel=1e-6)
    assert calibrated_params(dict(CALIBRATED)) == rows["mppi-calibrated"][1]
    assert SIM_RESIDUAL not in mppi_models(dict(CALIBRATED), None)


def _rows(controller: str, errors: list[float], crashed: list[bool] | None = None, du: float = 10.0) -> pd.DataFrame:
    n = len(errors)
    return pd.DataFrame({"flight": [f"f{i}" for i in range(n)], "controller": controller, "error_m": errors,
                         "crashed": crashed or [False] * n, "du_rpm": du})


def test_pairs_leave_out_crashed_flights_and_follow_the_pids_flights():
    pid = _rows("firmware-pid", [0.4, 0.3, 0.5, 0.2], du=50.0)
    # in another order, the third flight crashed: three pairs, f0, f1, f3
    mppi = _rows("mppi-analytical", [0.1, 0.1, 9.9, 0.1], [False, False, True, False]).iloc[[3, 1, 0, 2]]
    out = paired_with_pid(pd.concat([mppi, pid]), ["mppi-analytical"], seed=0).iloc[0]
    assert (out.flights, out.crashes, out.n_paired) == (4, 1, 3)
    assert out.pid_error_m == pytest.approx(np.mean([0.4, 0.3, 0.2]))
    assert out.error_m == pytest.approx(0.1)
    assert out.ratio == pytest.approx(0.1 / 0.3)
    assert out.diff_m == pytest.approx(0.1 - 0.3)
    assert out.diff_lo_m <= out.diff_m <= out.diff_hi_m
    assert (out.du_rpm, out.pid_du_rpm) == (10.0, 50.0)


def test_a_controller_that_crashed_everywhere_has_no_pair():
    rows = pd.concat([_rows("firmware-pid", [0.4, 0.3]), _rows("mppi-real-fitted", [1.0, 1.0], [True, True])])
    out = paired_with_pid(rows, ["mppi-real-fitted"], seed=0).iloc[0]
    assert (out.crashes, out.n_paired) == (2, 0) and pd.isna(out.ratio) and out.pid_error_m == pytest.approx(0.35)


def test_the_nanobench_network_is_loaded_only_with_the_dataset_it_was_trained_on(tmp_path):
    import json

    from quadmppi.core.errors import ConfigError
    from quadmppi.data.dataset import Dataset
    from quadmppi.evaluation.closed_loop import SIM_RESIDUAL_CHECKPOINT, load_sim_residual
    from quadmppi.learning.checkpoints import save_model
    from quadmppi.learning.training import TrainConfig
    from quadmppi.models.learned import build_learned

    models, data = tmp_path / "models", tmp_path / "data"
    models.mkdir(), data.mkdir()
    assert load_sim_residual(models, data) is None  # no checkpoint: the row is left out
    net = build_learned("mlp-residual")
    ds = Dataset(pd.DataFrame(), {"hash": "a" * 64, "config": {"physics": "nanobench"}})
    save_model(models / SIM_RESIDUAL_CHECKPOINT, net, ds, TrainConfig())
    with pytest.raises(ConfigError, match="nanobench.json is missing"):  # it cannot be checked
        load_sim_residual(models, data)
    (data / "nanobench.json").write_text(json.dumps({"hash": "b" * 64}))
    with pytest.raises(ConfigError, match="retrain it"):  # trained on another dataset
        load_sim_residual(models, data)
    (data / "nanobench.json").write_text(json.dumps({"hash": "a" * 64}))
    loaded = load_sim_residual(models, data)
    weights = net.state_dict()
    assert all(torch.equal(v, weights[k]) for k, v in loaded.state_dict().items())
