"""Policy checkpoints: a directory with ``model.safetensors`` (weights) and ``config.json`` (model type,
config fields, normalisation statistics, format and package version). No pickle anywhere.

``path`` may also be ``pretrained:NAME``, a checkpoint shipped inside the package (robossm_ros/pretrained/).
``load_policy(path)`` rebuilds the right model (RoboSSM, ICRT, or their MTL / language variants, which are
config flags) and checks every key, shape and dtype against the file, failing with an error that names the
file and the key.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from robossm_ros import __version__
from robossm_ros.data.episode import check_image_size
from robossm_ros.data.parsing import load_json
from robossm_ros.models.policy import SequencePolicy
from robossm_ros.models.registry import POLICY_CLASSES, build_policy

FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
_DTYPES = {"float32": torch.float32, "float64": torch.float64, "bfloat16": torch.bfloat16,
           "float16": torch.float16}
# Normalisation statistics are kept in config.json (human-readable), not among the weights.
_NORMALIZER_PREFIX = "normalizer."
MAX_CONFIG_BYTES = 1_000_000
"""Largest config.json read (the shipped ones are under 4 kB); a larger one is refused before it is read."""
CONFIG_SIZE_MAX = {
    "d_model": 4096, "n_layer": 64, "d_state": 256, "expand": 8, "d_conv": 64, "dt_rank": 4096, "n_head": 128,
    "ffn_hidden": 16384, "encoder.cnn_width": 256, "encoder.camera_feat": 4096, "encoder.proprio_feat": 4096,
    "encoder.language_feat": 4096, "encoder.language_dim": 4096,
}
"""Largest value a checkpoint's config may give each size (``encoder.image_size``: ``IMAGE_SIZE_RANGE``): 8x or
more the paper preset's (d_model 512, n_layer 4, d_state 16, cnn_width 16), so no trained model comes near
them, while a config.json from elsewhere cannot ask for a model no machine holds (d_model 1000000 asks
for terabytes). Within them, the weights' shapes are compared with the file before any is allocated."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message names the file and the key."""


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_policy(policy: SequencePolicy, path, extra: dict | None = None) -> Path:
    """Write ``policy`` to the directory ``path`` (created if needed; files replaced atomically).

    Args:
        policy: a RoboSSM / ICRT policy.
        path: checkpoint directory.
        extra: JSON-serialisable metadata to keep alongside (e.g. training epoch, data hash).

    Returns:
        The directory.
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    weights = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()
               if not k.startswith(_NORMALIZER_PREFIX)}
    dtype = str(policy.head[0].weight.dtype).removeprefix("torch.")
    meta = {
        "format_version": FORMAT_VERSION,
        "package_version": __version__,
        "model_type": policy.model_type,
        "name": policy.name,
        "dtype": dtype,
        "config": policy.config.to_dict(),
        # a never-set normaliser is the identity (mean 0, std 1), written as such: every checkpoint carries
        # its statistics, and one without them (null) is refused at load time
        "normalization": policy.normalization_stats(),
        "extra": extra or {},
    }
    text = json.dumps(meta, indent=2)  # fails here, before any file is written, if extra is not JSON
    _atomic_write(path / WEIGHTS_FILE, lambda p: save_file(weights, str(p), metadata={"format": "pt"}))
    _atomic_write(path / CONFIG_FILE, lambda p: p.write_text(text + "\n"))
    return path


PRETRAINED_PREFIX = "pretrained:"
PRETRAINED_DIR = Path(__file__).resolve().parents[1] / "pretrained"


def pretrained_names() -> list[str]:
    """The checkpoints shipped with the package (``pretrained:NAME`` loads one)."""
    return sorted(p.name for p in PRETRAINED_DIR.iterdir() if (p / CONFIG_FILE).is_file()) \
        if PRETRAINED_DIR.is_dir() else []


def resolve_checkpoint(path) -> Path:
    """The checkpoint directory of ``path`` (a directory, one of its two files, or ``pretrained:NAME``)."""
    if isinstance(path, str) and path.startswith(PRETRAINED_PREFIX):
        name = path[len(PRETRAINED_PREFIX):]
        if name not in pretrained_names():
            raise CheckpointError(f"{path}: no such shipped checkpoint; shipped: {pretrained_names()}")
        path = PRETRAINED_DIR / name
    path = Path(path)
    if path.is_file() and path.name in (WEIGHTS_FILE, CONFIG_FILE):
        path = path.parent
    if not path.is_dir():
        raise CheckpointError(f"{path}: not a checkpoint directory (expected {CONFIG_FILE} and {WEIGHTS_FILE})")
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        if not (path / name).is_file():
            raise CheckpointError(f"{path / name}: missing checkpoint file")
    return path


def read_checkpoint_info(path) -> dict:
    """The parsed and checked ``config.json`` of a checkpoint (without loading weights)."""
    cfg_path = resolve_checkpoint(path) / CONFIG_FILE
    try:
        size = cfg_path.stat().st_size
        if size > MAX_CONFIG_BYTES:
            raise CheckpointError(f"{cfg_path}: {size} bytes, more than the {MAX_CONFIG_BYTES} a config.json may "
                                  f"have (not a checkpoint's config)")
        text = cfg_path.read_text()
    except OSError as exc:  # e.g. permission denied
        raise CheckpointError(f"{cfg_path}: cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise CheckpointError(f"{cfg_path}: not valid JSON ({exc})") from None
    try:
        meta = load_json(text)
    except json.JSONDecodeError as exc:
        raise CheckpointError(f"{cfg_path}: not valid JSON ({exc})") from None
    except ValueError as exc:  # nested deeper than MAX_DEPTH (the interpreter's stack is no limit: ~990 levels pass)
        raise CheckpointError(f"{cfg_path}: not valid JSON (nested too deep to be a checkpoint's config: {exc})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{cfg_path}: expected a JSON object, got {type(meta).__name__}")
    for key in ("format_version", "package_version", "model_type", "dtype", "config", "normalization"):
        if key not in meta:
            raise CheckpointError(f"{cfg_path}: missing key {key!r}")
    if meta["format_version"] != FORMAT_VERSION:
        raise CheckpointError(f"{cfg_path}: key 'format_version' is {meta['format_version']!r}; this robossm_ros "
                              f"{__version__} reads format {FORMAT_VERSION}")
    if meta["model_type"] not in POLICY_CLASSES:
        raise CheckpointError(f"{cfg_path}: key 'model_type' is {meta['model_type']!r}, expected one of "
                              f"{sorted(POLICY_CLASSES)}")
    if meta["dtype"] not in _DTYPES:
        raise CheckpointError(f"{cfg_path}: key 'dtype' is {meta['dtype']!r}, expected one of {sorted(_DTYPES)}")
    if meta["normalization"] is None:
        raise CheckpointError(f"{cfg_path}: key 'normalization' is null; a checkpoint must carry its normalisation "
                              f"statistics (proprio and actions mean/std), or it would be served unnormalised")
    if meta["package_version"] != __version__:
        # The format version is the compatibility contract; a different package version is only noted.
        warnings.warn(f"{cfg_path}: written by robossm_ros {meta['package_version']}, loading with {__version__}")
    return meta


TEST_GAMMA_KEY = "test_gamma"
"""``extra`` key of a checkpoint's config.json: the beta-scaling it is served at unless told otherwise."""


def test_gamma(meta: dict, cfg_path="config.json") -> float:
    """The test-time beta-scaling a checkpoint is served at: its ``extra.test_gamma`` (the gamma its
    evaluation chose), 1 (the trained model) where it records none.

    Raises:
        CheckpointError: a value that is not a number in (0, 1], naming the file and key.
    """
    extra = meta.get("extra") if isinstance(meta.get("extra"), dict) else {}
    value = extra.get(TEST_GAMMA_KEY, 1.0)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value <= 1:
        raise CheckpointError(f"{cfg_path}: key 'extra.{TEST_GAMMA_KEY}' is {value!r}; expected a beta-scaling "
                              f"in (0, 1]")
    return float(value)


def checkpoint_image_size(path) -> int:
    """The camera image side a checkpoint takes (its ``encoder.image_size``), read from its config.json
    without loading weights: what serves or evaluates it (policy_node, sim_bridge_node, the evaluations)
    renders and fits images to.

    Raises:
        CheckpointError: the checkpoint cannot be read, or its config has no valid image size.
    """
    meta = read_checkpoint_info(path)
    try:
        return check_image_size(meta["config"]["encoder"]["image_size"], "encoder.image_size")
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{resolve_checkpoint(path) / CONFIG_FILE}: key 'config.encoder.image_size': "
                              f"{exc if isinstance(exc, ValueError) else 'missing'}") from None


def _check_config_values(d: Mapping, config_cls, cfg_path: Path, prefix: str = "") -> None:
    """Each value of ``d`` (a config as config.json holds it) of the type its field's default has, and each
    size within CONFIG_SIZE_MAX: unchecked, a float, string or huge size fails deep inside the model's
    construction (TypeError, RuntimeError), naming neither the file nor the key. Missing and unknown keys
    are left to ``from_dict``, which names them."""
    for f in dataclasses.fields(config_cls):
        if f.name not in d:
            continue
        key, value = prefix + f.name, d[f.name]
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        where = f"{cfg_path}: key 'config.{key}'"
        if dataclasses.is_dataclass(default):
            if not isinstance(value, Mapping):
                raise CheckpointError(f"{where} must be an object, got {value!r}")
            _check_config_values(value, type(default), cfg_path, key + ".")
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise CheckpointError(f"{where} must be true or false, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise CheckpointError(f"{where} must be an integer, got {value!r}")
            high = CONFIG_SIZE_MAX.get(key)
            if high is not None and not 0 <= value <= high:
                raise CheckpointError(f"{where} is {value}; a checkpoint's sizes lie in [0, {high}] "
                                      f"(robossm_ros.models.checkpoint.CONFIG_SIZE_MAX)")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise CheckpointError(f"{where} must be a finite number, got {value!r}")
        elif isinstance(default, str) and not isinstance(value, str):
            raise CheckpointError(f"{where} must be a string, got {value!r}")


def _open_weights(w_path: Path):
    """``safe_open`` of the weights file, after checking it can be read: safetensors reports a file it may not
    read (permission denied) as "No such file or directory"."""
    try:
        with open(w_path, "rb"):
            pass
    except OSError as exc:
        raise CheckpointError(f"{w_path}: cannot be read ({exc.strerror or exc})") from None
    return safe_open(str(w_path), framework="pt")


def load_policy(path, device: str | torch.device = "cpu") -> SequencePolicy:
    """Rebuild a policy from a checkpoint directory (or either file in it).

    The config's values are checked (types, sizes within :data:`CONFIG_SIZE_MAX`), and the weights' names
    and shapes compared with the file on a model built without memory (torch's meta device), before the
    model is built for real.

    Raises:
        CheckpointError (a ValueError): missing or unreadable file, bad JSON, missing/unknown key, a config
            value of the wrong type or out of range, other format version, missing or unexpected weight,
            shape or dtype mismatch, a NaN or inf weight, corrupt weights file, missing or bad normalisation
            statistics; naming file and key.
    """
    root = resolve_checkpoint(path)
    meta = read_checkpoint_info(root)
    cfg_path, w_path = root / CONFIG_FILE, root / WEIGHTS_FILE
    config_cls = POLICY_CLASSES[meta["model_type"]].config_class
    if not isinstance(meta["config"], dict):
        raise CheckpointError(f"{cfg_path}: key 'config' must be an object")
    _check_config_values(meta["config"], config_cls, cfg_path)
    try:
        config = config_cls.from_dict(meta["config"], source=f"{cfg_path}: key 'config'")
    except (TypeError, ValueError) as exc:
        raise CheckpointError(str(exc) if str(cfg_path) in str(exc) else f"{cfg_path}: key 'config': {exc}") from None
    dtype = _DTYPES[meta["dtype"]]
    with torch.device("meta"):  # names and shapes only: nothing is allocated
        skeleton = build_policy(meta["model_type"], config)
    shapes = {k: tuple(v.shape) for k, v in skeleton.state_dict().items() if not k.startswith(_NORMALIZER_PREFIX)}
    try:
        with _open_weights(w_path) as f:
            found = set(f.keys())
            missing, unexpected = sorted(set(shapes) - found), sorted(found - set(shapes))
            if missing:
                raise CheckpointError(f"{w_path}: missing weight key(s) {missing[:5]}"
                                      f"{' ...' if len(missing) > 5 else ''} for a {meta['model_type']} model")
            if unexpected:
                raise CheckpointError(f"{w_path}: unexpected weight key(s) {unexpected[:5]}"
                                      f"{' ...' if len(unexpected) > 5 else ''} for a {meta['model_type']} model")
            for key, shape in shapes.items():
                got = tuple(f.get_slice(key).get_shape())
                if got != shape:
                    raise CheckpointError(f"{w_path}: key {key!r} has shape {got}, the config in "
                                          f"{cfg_path.name} gives {shape}")
            policy = build_policy(meta["model_type"], config).to(dtype)  # every weight fits the file's
            state = {}
            for key, ref in policy.state_dict().items():
                if key.startswith(_NORMALIZER_PREFIX):
                    continue
                t = f.get_tensor(key)
                if t.dtype != ref.dtype:
                    raise CheckpointError(f"{w_path}: key {key!r} is {t.dtype}, {cfg_path.name} says {ref.dtype}")
                if t.is_floating_point() and not bool(torch.isfinite(t).all()):
                    # a NaN weight would load, report ready and answer nothing (every action NaN)
                    bad = int((~torch.isfinite(t)).sum())
                    raise CheckpointError(f"{w_path}: key {key!r} has {bad} non-finite value(s) (NaN or inf) "
                                          f"of {t.numel()}: a corrupt or diverged checkpoint")
                state[key] = t
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{w_path}: not a readable safetensors file ({exc})") from None
    policy.load_state_dict(state, strict=False)
    try:
        policy.set_normalization(meta["normalization"])
    except ValueError as exc:
        raise CheckpointError(f"{cfg_path}: key 'normalization': {exc}") from None
    policy.test_gamma = test_gamma(meta, cfg_path)
    return policy.to(device)


def checkpoint_digest(path) -> str:
    """sha256 of a checkpoint's weights and config (for results files that must trace to a checkpoint)."""
    root = resolve_checkpoint(path)
    h = hashlib.sha256()
    for name in (CONFIG_FILE, WEIGHTS_FILE):
        h.update((root / name).read_bytes())
    return h.hexdigest()
