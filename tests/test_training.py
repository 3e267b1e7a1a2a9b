"""Training is reproducible (bounded by epochs and iterations, not by the clock) and checkpoints hold
tensors and plain data only (loading one never runs code)."""

import dataclasses
import math
import os
import shlex
import time

import pandas as pd
import pytest
import torch

from quadmppi.core.errors import ConfigError
from quadmppi.data.dataset import Dataset, DatasetConfig, generate_dataset, load_dataset
from quadmppi.learning import training
from quadmppi.learning.checkpoints import load_history, load_model, read_checkpoint, save_model
from quadmppi.learning.training import TrainConfig, TrainingTimeout, train_model


@pytest.fixture(autouse=True)
def _threads():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    cfg = DatasetConfig(physics="explicit", n_episodes=3, n_drones=2, seed=0)
    return load_dataset(generate_dataset(cfg, tmp_path_factory.mktemp("explicit"), progress=False, workers=1))


def _small(kind: str, **kw) -> TrainConfig:
    """Both phases, a partial last fine-tuning block (60 = 50 + 10), a second or two."""
    cfg = TrainConfig.default(kind)
    base = dict(epochs=3, max_samples=3000, rollout_iters=60, rollout_batch=32, rollout_steps=min(cfg.rollout_steps, 3))
    return dataclasses.replace(cfg, **(base | kw))


@pytest.fixture(scope="module")
def paper(ds):
    cfg = _small("mlp-paper", epochs=2)
    model, hist = train_model("mlp-paper", ds, cfg, progress=False)
    return model, hist, cfg


def _fast_clock(monkeypatch, factor: float):
    """time.perf_counter running ``factor`` × faster than the real one from now on."""
    real = time.perf_counter
    t0 = real()
    monkeypatch.setattr(time, "perf_counter", lambda: t0 + factor * (real() - t0))


def _jumping_clock(monkeypatch, step_s: float):
    """time.perf_counter that also jumps ``step_s`` ahead at every reading (an ever slower machine, deterministic)."""
    import itertools

    real, calls = time.perf_counter, itertools.count(1)
    monkeypatch.setattr(time, "perf_counter", lambda: real() + step_s * next(calls))


# -- deterministic budgets --------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["mlp-paper", "mlp-residual"])
def test_same_seed_gives_bit_identical_weights_under_a_jumping_clock(kind, ds, monkeypatch):
    cfg = _small(kind, max_seconds=math.inf)  # no safety cap: the fake clock passes any
    ref, ref_hist = train_model(kind, ds, cfg, progress=False)
    with monkeypatch.context() as m:
        _jumping_clock(m, 1000.0)  # every reading of the clock 1000 s after the one before
        fast, fast_hist = train_model(kind, ds, cfg, progress=False)
    a, b = ref.state_dict(), fast.state_dict()
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    cols = ["phase", "epoch", "train_loss", "val_loss", "lr"]
    pd.testing.assert_frame_equal(ref_hist[cols], fast_hist[cols])
    # the fake clock was read (a record ≥ 1000 s after the start); the real run took less than that
    assert fast_hist["wall_s"].max() >= 1000.0 > ref_hist["wall_s"].max()
    if kind == "mlp-residual":
        assert list(ref_hist[ref_hist.phase == "rollout"].epoch) == [0, 50, 60]


def test_a_given_model_is_trained_in_place_as_a_fresh_one_would_be(ds):
    """``train_model(model=...)``: the same weights as the model train_model builds itself; mismatches named."""
    from quadmppi.models.learned import MLPConfig, build_learned

    cfg = _small("mlp-residual", epochs=2, rollout_iters=10)
    ref, _ = train_model("mlp-residual", ds, cfg, progress=False)
    torch.manual_seed(cfg.seed)  # what train_model does before it builds one
    mine = build_learned("mlp-residual")
    out, _ = train_model("mlp-residual", ds, cfg, progress=False, model=mine)
    assert out is mine
    for (k, a), b in zip(ref.state_dict().items(), out.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    with pytest.raises(ConfigError, match="does not match kind='mlp-paper'"):
        train_model("mlp-paper", ds, cfg, progress=False, model=build_learned("mlp-residual"))
    with pytest.raises(ConfigError, match="and model_cfg="):
        train_model("mlp-residual", ds, cfg, MLPConfig(kind="mlp-residual", history=2), progress=False,
                    model=build_learned("mlp-residual"))
    with pytest.raises(ConfigError, match="must be a trainable LearnedModel"):
        train_model("mlp-residual", ds, cfg, progress=False, model=ref.for_inference())


def test_safety_cap_raises_naming_the_limit(ds, monkeypatch):
    _fast_clock(monkeypatch, 1e6)  # every second counts as ~12 days
    with pytest.raises(TrainingTimeout, match=r"max_seconds=7\b.*raise max_seconds or lower epochs"):
        train_model("mlp-paper", ds, _small("mlp-paper", max_seconds=7.0), progress=False)


def test_safety_cap_also_covers_the_rollout_phase(ds, monkeypatch):
    model = train_model("mlp-residual", ds, _small("mlp-residual", rollout_iters=0), progress=False)[0]
    gen = torch.Generator().manual_seed(0)
    _fast_clock(monkeypatch, 1e6)
    with pytest.raises(TrainingTimeout, match=r"max_seconds=3\b.*rollout iteration 0"):
        training._finetune_rollout(model, ds.split("train"), ds.split("val"), _small("mlp-residual", max_seconds=3.0),
                                   gen)


def test_train_config_has_no_wall_clock_budgets():
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    assert "rollout_seconds" not in names
    assert TrainConfig().max_seconds >= 600  # a cap, not a budget
    assert TrainConfig.default("mlp-paper").epochs == 12
    res = TrainConfig.default("mlp-residual")
    assert (res.epochs, res.rollout_iters) == (30, 400)
    with pytest.raises(ConfigError, match="max_seconds"):
        TrainConfig(max_seconds=0)
    with pytest.raises(ConfigError, match="rollout_iters"):
        TrainConfig(rollout_iters=-1)


# -- small defects ------------------------------------------------------------------------------------


def test_never_finite_validation_loss_is_a_clear_error(ds):
    df = ds.df.copy()
    val = df["episode"].isin(ds.meta["split"]["val"])
    df.loc[val, "vx"] = math.nan  # NaN labels in the validation split only
    bad = Dataset(df=df, meta=ds.meta)
    with pytest.raises(ConfigError, match="validation loss was never finite in 2 epoch"):
        train_model("mlp-paper", bad, _small("mlp-paper", epochs=2, patience=5), progress=False)


def test_last_partial_rollout_block_is_averaged_over_its_own_iterations(ds, monkeypatch):
    model = train_model("mlp-residual", ds, _small("mlp-residual", rollout_iters=0), progress=False)[0]

    def unit_loss(model, xs, us):  # a loss of exactly 1 with a gradient
        return 1.0 + 0.0 * sum(p.sum() for p in model.net.parameters())

    monkeypatch.setattr(training, "rollout_loss", unit_loss)
    hist = training._finetune_rollout(model, ds.split("train"), ds.split("val"), _small("mlp-residual"),
                                      torch.Generator().manual_seed(0))
    assert [h["epoch"] for h in hist] == [0, 50, 60]
    assert [h["train_loss"] for h in hist[1:]] == [1.0, 1.0]  # the 10-iteration block: 10 / 10, not 10 / 50


# -- checkpoints that cannot run code ------------------------------------------------------------------


def _plain_only(obj) -> bool:
    if isinstance(obj, dict):
        return all(isinstance(k, str) and _plain_only(v) for k, v in obj.items())
    if isinstance(obj, list):
        return all(_plain_only(v) for v in obj)
    return isinstance(obj, str | int | float | bool | type(None) | torch.Tensor)


def test_checkpoint_holds_tensors_and_plain_data_only(paper, ds, tmp_path):
    model, hist, cfg = paper
    path = save_model(tmp_path / "m.pt", model, ds, cfg, hist)
    payload = torch.load(path, map_location="cpu", weights_only=True)
    assert _plain_only(payload)
    assert {type(v) for col in payload["history"].values() for v in col} <= {str, int, float}
    assert set(payload["history"]) == set(hist.columns)
    pd.testing.assert_frame_equal(load_history(path), hist, check_dtype=False)
    loaded = load_model(path, dataset_hash=ds.hash, model_config=model.cfg)
    assert len(loaded.train_history) == len(hist)


class _SideEffect:
    """Unpickling this runs a shell command (what a malicious checkpoint would do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(str(self.marker))}",))


def test_a_checkpoint_that_would_run_code_is_refused(paper, ds, tmp_path):
    model, hist, cfg = paper
    good = save_model(tmp_path / "good.pt", model, ds, cfg, hist)
    payload = read_checkpoint(good)
    marker = tmp_path / "pwned"
    payload["history"] = _SideEffect(marker)
    evil = tmp_path / "evil.pt"
    torch.save(payload, evil)
    for load in (load_model, load_history, read_checkpoint):
        with pytest.raises(ConfigError, match=r"refused: unpickling them could run code") as err:
            load(evil)
        assert "system" in str(err.value)  # names the refused global
    assert not marker.exists()  # the side effect never happened


def test_unknown_model_config_key_is_named(paper, ds, tmp_path):
    model, hist, cfg = paper
    payload = read_checkpoint(save_model(tmp_path / "m.pt", model, ds, cfg, hist))
    payload["model_config"]["dropout"] = 0.1
    torch.save(payload, tmp_path / "extra.pt")
    with pytest.raises(ConfigError, match=r"\['dropout'\] unknown; allowed: \['kind', 'hidden', 'layers'"):
        load_model(tmp_path / "extra.pt")


def test_non_finite_weights_are_refused_naming_the_tensor(paper, ds, tmp_path):
    model, hist, cfg = paper
    payload = read_checkpoint(save_model(tmp_path / "m.pt", model, ds, cfg, hist))
    payload["state_dict"]["net.3.weight"][0, 0] = math.nan
    torch.save(payload, tmp_path / "nan.pt")
    with pytest.raises(ConfigError, match=r"tensor 'net.3.weight' holds 1 non-finite"):
        load_model(tmp_path / "nan.pt")


def test_model_config_from_dict_round_trip_and_refusals():
    from quadmppi.models.learned import MLPConfig

    cfg = MLPConfig.default("mlp-residual")
    assert MLPConfig.from_dict(cfg.as_dict()) == cfg
    with pytest.raises(ConfigError, match=r"\['width'\] unknown; allowed"):
        MLPConfig.from_dict({**cfg.as_dict(), "width": 3})
    with pytest.raises(ConfigError, match="batch_norm"):
        MLPConfig.from_dict({**cfg.as_dict(), "batch_norm": "yes"})
