"""Saving and loading a :class:`~preafford.learning.networks.Module` without pickle.

A checkpoint is two files side by side:

* weights: a safetensors file (tensors only; loading it can never execute code);
* config: a JSON file ``{"format", "format_version", "action", "config", "meta"}`` with
  the :class:`~preafford.learning.networks.ModuleConfig` fields and free-form ``meta``
  (training step, data set, metrics: anything JSON can hold).

Paths: a path ending in ``.safetensors`` or ``.json`` names the pair ``<stem>.safetensors``
+ ``<stem>.json`` (so one folder can hold ``grasp.*`` and ``push.*``); any other path is
a folder holding :data:`WEIGHTS_NAME` + :data:`CONFIG_NAME`.

Loading checks everything and says what is wrong: a missing file, a corrupt or
truncated weights file, a config of another format version or action space, config
fields that do not exist, and weights that do not fit the config (missing, unexpected
or mis-shaped tensors, by key).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from preafford.learning.networks import Module, ModuleConfig

#: What the "format" field of every config file says.
FORMAT_NAME = "preafford-module"
#: Bumped whenever the layout of the files or the network changes incompatibly.
FORMAT_VERSION = 1
#: File names inside a checkpoint folder.
WEIGHTS_NAME = "weights.safetensors"
CONFIG_NAME = "config.json"
WEIGHTS_SUFFIX = ".safetensors"
CONFIG_SUFFIX = ".json"
#: The safetensors metadata key under which the weights file names its format and action.
HEADER_KEY = "preafford"
#: Longest list of keys quoted in one error message.
MAX_KEYS_SHOWN = 8


class CheckpointError(ValueError):
    """A checkpoint exists but cannot be used (the message says why and what to do)."""


@dataclass(frozen=True)
class Checkpoint:
    """What :func:`load_checkpoint` returns."""

    module: Module
    config: ModuleConfig
    meta: dict
    weights_path: Path
    config_path: Path


def checkpoint_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """(weights file, config file) that ``path`` names (see the module docstring)."""
    p = Path(path)
    if p.suffix in (WEIGHTS_SUFFIX, CONFIG_SUFFIX):
        return p.with_suffix(WEIGHTS_SUFFIX), p.with_suffix(CONFIG_SUFFIX)
    return p / WEIGHTS_NAME, p / CONFIG_NAME


def _atomic_write(path: Path, write) -> None:
    """Write through a temporary file in the same folder, then rename over ``path``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def save_module(
    path: str | os.PathLike,
    module: Module,
    config: ModuleConfig | None = None,
    meta: dict | None = None,
) -> tuple[Path, Path]:
    """Write ``module``'s weights (safetensors) and ``config`` + ``meta`` (JSON).

    ``config`` defaults to ``module.config`` and must equal it. Returns the two paths.
    """
    config = module.config if config is None else config
    if config != module.config:
        raise ValueError("save_module: config differs from module.config; pass module.config")
    meta = {} if meta is None else meta
    document = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "action": config.action,
        "config": config.to_dict(),
        "meta": meta,
    }
    try:
        text = json.dumps(document, indent=2, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise ValueError(f"save_module: meta must be JSON-serialisable ({err})") from err
    weights_path, config_path = checkpoint_paths(path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in module.state_dict().items()}
    # One metadata key holding sorted JSON: safetensors writes a multi-key metadata map in
    # a per-process random order, which would make equal weights give unequal files.
    header = json.dumps(
        {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "action": config.action},
        sort_keys=True,
    )
    _atomic_write(weights_path, lambda tmp: save_file(tensors, tmp, metadata={HEADER_KEY: header}))
    _atomic_write(config_path, lambda tmp: Path(tmp).write_text(text + "\n"))
    return weights_path, config_path


def _read_config(config_path: Path, action: str | None) -> tuple[ModuleConfig, dict]:
    try:
        document = json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise CheckpointError(f"checkpoint config {config_path} is not valid JSON: {err}") from err
    if not isinstance(document, dict) or document.get("format") != FORMAT_NAME:
        raise CheckpointError(
            f"{config_path} is not a PreAfford module config (its 'format' is not "
            f"{FORMAT_NAME!r}); point load_module at a file written by save_module"
        )
    version = document.get("format_version")
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{config_path} has format version {version!r}, this code reads version "
            f"{FORMAT_VERSION}; re-export the checkpoint with this version of preafford"
        )
    missing = [k for k in ("action", "config", "meta") if k not in document]
    if missing:
        raise CheckpointError(f"{config_path} lacks the fields {missing}")
    if action is not None and document["action"] != action:
        raise CheckpointError(
            f"{config_path} holds a {document['action']!r} module, but a {action!r} module "
            "was requested; load the other checkpoint file"
        )
    try:
        config = ModuleConfig.from_dict(document["config"])
    except (TypeError, ValueError) as err:
        raise CheckpointError(f"{config_path}: invalid module config: {err}") from err
    if config.action != document["action"]:
        raise CheckpointError(
            f"{config_path}: 'action' says {document['action']!r} but config.action says "
            f"{config.action!r}; the file was edited inconsistently"
        )
    return config, document["meta"]


def _shown(keys: list[str]) -> str:
    more = len(keys) - MAX_KEYS_SHOWN
    return ", ".join(keys[:MAX_KEYS_SHOWN]) + (f" and {more} more" if more > 0 else "")


def _check_weights(
    weights: dict[str, torch.Tensor], module: Module, weights_path: Path, config_path: Path
) -> None:
    expected = module.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    problems = []
    if missing:
        problems.append(f"missing tensors: {_shown(missing)}")
    if unexpected:
        problems.append(f"unexpected tensors: {_shown(unexpected)}")
    for key in sorted(set(expected) & set(weights)):
        want, have = expected[key], weights[key]
        if tuple(want.shape) != tuple(have.shape):
            problems.append(
                f"{key} has shape {tuple(have.shape)} in the weights but the config needs "
                f"{tuple(want.shape)}"
            )
        elif want.dtype != have.dtype:
            problems.append(f"{key} has dtype {have.dtype}, the module needs {want.dtype}")
    if problems:
        raise CheckpointError(
            f"the weights {weights_path} do not match the config {config_path}: "
            + "; ".join(problems)
            + ". Were the two files written by the same save_module call?"
        )


def _read_weights(weights_path: Path) -> tuple[dict[str, torch.Tensor], dict]:
    """Tensors and the :data:`HEADER_KEY` metadata of a safetensors file ({} if absent).
    Nothing is executed: safetensors holds tensors and strings only."""
    try:
        with safe_open(str(weights_path), framework="pt", device="cpu") as f:
            metadata = f.metadata() or {}
            weights = {key: f.get_tensor(key) for key in f.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError, RuntimeError) as err:
        raise CheckpointError(
            f"the weights file {weights_path} is corrupt or truncated ({err}); "
            "re-save or re-download it"
        ) from err
    try:
        header = json.loads(metadata.get(HEADER_KEY, "{}"))
    except json.JSONDecodeError as err:
        raise CheckpointError(f"the weights file {weights_path} has a corrupt header") from err
    return weights, header if isinstance(header, dict) else {}


def load_checkpoint(
    path: str | os.PathLike, action: str | None = None, device: str | torch.device = "cpu"
) -> Checkpoint:
    """Load a checkpoint written by :func:`save_module` (safetensors + JSON only).

    ``action``: if given ("push" or "grasp"), the checkpoint must hold that module.
    The module is returned in eval mode on ``device``.
    """
    weights_path, config_path = checkpoint_paths(path)
    absent = [str(p) for p in (weights_path, config_path) if not p.is_file()]
    if absent:
        raise FileNotFoundError(
            f"no complete checkpoint at {path}: missing {', '.join(absent)} (a checkpoint "
            f"is a weights file {WEIGHTS_SUFFIX} plus a config file {CONFIG_SUFFIX}, as "
            "written by save_module)"
        )
    config, meta = _read_config(config_path, action)
    weights, header = _read_weights(weights_path)
    if header.get("action", config.action) != config.action:
        raise CheckpointError(
            f"the weights {weights_path} belong to a {header['action']!r} module but the "
            f"config {config_path} describes a {config.action!r} module; pair the right files"
        )
    module = Module(config)
    _check_weights(weights, module, weights_path, config_path)
    module.load_state_dict(weights, strict=True)
    return Checkpoint(module.to(device).eval(), config, meta, weights_path, config_path)


def load_module(
    path: str | os.PathLike, action: str | None = None, device: str | torch.device = "cpu"
) -> Module:
    """:func:`load_checkpoint` without the metadata: the Module, in eval mode."""
    return load_checkpoint(path, action, device).module
