"""Checkpoints of the learned models: weights, normalisers, configs, history and provenance.

A checkpoint holds tensors and plain data only (dicts, lists, str, int, float, bool, None), and is
read with ``torch.load(..., weights_only=True)``: loading a file never runs code from it. A file
that holds anything else is refused with a ConfigError.
"""

from __future__ import annotations

import re
import zipfile
from dataclasses import asdict
from pathlib import Path

import pandas as pd
import torch

import quadmppi
from quadmppi.core.devices import resolve_device
from quadmppi.core.errors import ConfigError
from quadmppi.core.io import atomic_write
from quadmppi.data.dataset import Dataset
from quadmppi.learning.training import TrainConfig
from quadmppi.models.analytical import AnalyticalModel
from quadmppi.models.learned import LearnedModel, MLPConfig, build_learned

FORMAT = 2
"""Checkpoint format: 2 = plain data + tensors only (weights_only); 1 (before) pickled a DataFrame's lists."""

_PRIMITIVES = (str, int, float, bool, type(None))

_Plain = str | int | float | bool | None | dict[str, "_Plain"] | list["_Plain"]
"""Plain data: what a checkpoint stores besides tensors."""


def _plain(value: object, where: str) -> _Plain:
    """``value`` as plain data (numpy scalars → Python scalars); ConfigError on anything else."""
    if isinstance(value, _PRIMITIVES):
        return value
    if hasattr(value, "item") and getattr(value, "ndim", None) == 0:  # numpy / torch scalar
        return _plain(value.item(), where)
    if isinstance(value, dict):
        return {str(k): _plain(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v, f"{where}[{i}]") for i, v in enumerate(value)]
    raise ConfigError(f"{where} holds a {type(value).__name__}; a checkpoint stores plain data and tensors only")


def history_to_plain(history: pd.DataFrame | None) -> dict[str, list] | None:
    """A training history as {column: [str | int | float | None, ...]}."""
    if history is None:
        return None
    return {str(c): _plain(history[c].tolist(), f"history[{c!r}]") for c in history.columns}


def save_model(path: str | Path, model: LearnedModel, dataset: Dataset, train_cfg: TrainConfig,
               history: pd.DataFrame | None = None) -> Path:
    """Write weights + normalisation + configs + the dataset's hash atomically (plain data + tensors)."""
    path = Path(path)
    if getattr(model, "frozen", False):
        raise ConfigError("cannot save a frozen inference copy (for_inference()); save the original model")
    payload = {
        "format": FORMAT,
        "kind": model.cfg.kind,
        "model_config": _plain(model.cfg.as_dict(), "model_config"),
        "train_config": _plain(asdict(train_cfg), "train_config"),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "dataset_hash": str(dataset.hash),
        "physics": str(dataset.meta["config"]["physics"]),
        "quadmppi_version": str(quadmppi.__version__),
        "history": history_to_plain(history),
    }
    atomic_write(path, lambda tmp: torch.save(payload, tmp))
    return path


def read_checkpoint(path: str | Path) -> dict:
    """The raw payload of a checkpoint, read with ``weights_only=True``.

    Tensors and plain data only: a file holding other objects is refused and nothing from it runs.
    """
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"checkpoint {path} does not exist; train it with notebooks/02_train.ipynb")
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"{path} is not a readable checkpoint (not a torch.save archive); retrain it")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        msg = str(exc)
        if "Weights only load failed" in msg:
            found = re.search(r"unsupported GLOBAL \S+|Unsupported global: GLOBAL \S+|Unsupported operand \d+", msg)
            what = found.group(0) if found else type(exc).__name__
            raise ConfigError(
                f"{path} holds objects other than tensors and plain data ({what}); "
                "refused: unpickling them could run code. A quadmppi checkpoint holds only tensors, numbers, "
                "strings, lists and dicts; retrain it with notebooks/02_train.ipynb (make report)") from None
        raise ConfigError(f"{path} is not a readable checkpoint: {type(exc).__name__}: {msg[:300]}") from None
    if not isinstance(payload, dict):
        raise ConfigError(f"{path} holds a {type(payload).__name__}, not a dict; it is not a quadmppi checkpoint")
    return payload


def load_model(path: str | Path, dataset_hash: str | None = None, model_config: MLPConfig | None = None,
               device: str | torch.device = "cpu") -> LearnedModel:
    """Load a checkpoint.

    Refuses one whose dataset hash or model config differs from what is expected, whose model config
    has unknown keys, or whose weights are not finite.
    """
    path = Path(path)
    payload = read_checkpoint(path)
    for key in ("kind", "model_config", "state_dict", "dataset_hash"):
        if key not in payload:
            raise ConfigError(f"{path} lacks {key!r}; it is not a quadmppi checkpoint")
    if dataset_hash is not None and payload["dataset_hash"] != dataset_hash:
        raise ConfigError(f"{path} was trained on dataset {str(payload['dataset_hash'])[:12]}…, not on the expected "
                          f"{dataset_hash[:12]}…; retrain it (make report reruns what is out of date)")
    try:
        cfg = MLPConfig.from_dict(payload["model_config"])
    except (ConfigError, TypeError) as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if payload["kind"] != cfg.kind:
        raise ConfigError(f"{path}: kind={payload['kind']!r} but its model config says {cfg.kind!r}")
    if model_config is not None and model_config != cfg:
        raise ConfigError(f"{path} has model config {cfg}, expected {model_config}")
    state = payload["state_dict"]
    if not isinstance(state, dict):
        raise ConfigError(f"{path}: state_dict is a {type(state).__name__}, not a dict of tensors")
    for name, t in state.items():
        if not isinstance(t, torch.Tensor):
            raise ConfigError(f"{path}: state_dict entry {name!r} is a {type(t).__name__}, not a tensor")
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise ConfigError(f"{path}: tensor {name!r} holds {bad} non-finite value(s) (NaN/inf) of {t.numel()}; "
                              "the training diverged or the file is damaged — retrain it")
    model = build_learned(cfg.kind, cfg)
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise ConfigError(f"{path}: weights do not fit the config {cfg}: {exc}") from exc
    model.train_history = _history_frame(path, payload.get("history"))
    return model.eval().to(resolve_device(device))


def _history_frame(path: Path, history: object) -> pd.DataFrame:
    if history is None:
        return pd.DataFrame()
    if not isinstance(history, dict) or not all(isinstance(v, list) for v in history.values()):
        raise ConfigError(f"{path}: history must be a dict of lists, not {type(history).__name__}")
    return pd.DataFrame(history)


def load_history(path: str | Path) -> pd.DataFrame:
    """The training history of a checkpoint (one row per epoch / fine-tuning block), read safely."""
    path = Path(path)
    payload = read_checkpoint(path)
    return _history_frame(path, payload.get("history"))


def get_model(physics: str, name: str, models_dir: str | Path = "models", data_dir: str | Path = "data",
              device: str | torch.device = "cpu") -> AnalyticalModel | LearnedModel:
    """Any registered model for a physics.

    'oracle' is built from the physics; 'analytical' too, with its actuator (motor time constant and latency)
    identified from the physics' dataset ``data_dir/<physics>.parquet`` (``learning.identify.world_actuator``: none
    on the ideal worlds, where it is the plain analytical model); without that dataset it is the nominal one. A
    learned one is loaded from ``models_dir/<physics>-<name>.pt`` and checked against the hash in
    ``data_dir/<physics>.json`` (a missing metadata file is refused: the checkpoint could not be verified).
    """
    import json

    from quadmppi.models.registry import get_model_spec, physical_model

    if name == "analytical" and (Path(data_dir) / f"{physics}.parquet").exists():
        from quadmppi.learning.identify import identified_model, world_actuator
        from quadmppi.sim import get_physics

        return identified_model(world_actuator(physics, str(data_dir)), get_physics(physics).params, device)
    if not get_model_spec(name).learned:
        return physical_model(name, physics, device=device)
    meta = Path(data_dir) / f"{physics}.json"
    if not meta.exists():
        raise ConfigError(f"dataset metadata {meta} is missing, so checkpoint {physics}-{name}.pt cannot be checked "
                          "against the data it was trained on; regenerate the dataset (make report)")
    try:
        expected = json.loads(meta.read_text())["hash"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(f"{meta} is not valid dataset metadata ({exc}); regenerate the dataset") from exc
    return load_model(Path(models_dir) / f"{physics}-{name}.pt", dataset_hash=expected, device=device)


def model_inputs(physics: str, name: str, models_dir: str | Path = "models",
                 data_dir: str | Path = "data") -> list[Path]:
    """The files :func:`get_model` reads for this model ('none', the PID's, and the physical ones: none).

    'analytical' reads its world's dataset (the identified actuator), a learned model its checkpoint and the
    dataset metadata it is checked against. The evaluation's cache (``evaluation.cache``) hashes them.
    """
    from quadmppi.models.registry import NO_MODEL, get_model_spec

    if name == "analytical":  # the fit reads the flights of the training split the metadata holds
        return [Path(data_dir) / f"{physics}.parquet", Path(data_dir) / f"{physics}.json"]
    if name == NO_MODEL or not get_model_spec(name).learned:
        return []
    return [Path(models_dir) / f"{physics}-{name}.pt", Path(data_dir) / f"{physics}.json"]
