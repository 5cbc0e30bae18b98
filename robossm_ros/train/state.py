"""Resumable training state without pickle: optimiser tensors in safetensors, scalars in JSON."""
from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path
from typing import Callable

import torch
from safetensors.torch import load_file, save_file


def save_train_state(path: Path, optimizer: torch.optim.Optimizer, meta: dict) -> None:
    """Write ``path``.safetensors (optimiser moments) and ``path``.json (step, epoch, rng, ...) atomically."""
    tensors, scalars = {}, {}
    for pid, st in optimizer.state_dict()["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{pid}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars[f"{pid}.{k}"] = v
    meta = dict(meta, optimizer_scalars=scalars,
                param_groups=[{k: v for k, v in g.items() if k != "params"}
                              for g in optimizer.state_dict()["param_groups"]])
    tmp_t, tmp_j = path.with_suffix(".safetensors.tmp"), path.with_suffix(".json.tmp")
    save_file(tensors, str(tmp_t))
    tmp_j.write_text(json.dumps(meta, indent=1))
    os.replace(tmp_t, path.with_suffix(".safetensors"))
    os.replace(tmp_j, path.with_suffix(".json"))


def load_train_state(path: Path, optimizer: torch.optim.Optimizer) -> dict:
    """Restore the optimiser from ``save_train_state`` files; return the JSON metadata.

    Raises:
        ValueError: the files do not match this optimiser (another model or parameter count).
    """
    meta = json.loads(path.with_suffix(".json").read_text())
    tensors = load_file(str(path.with_suffix(".safetensors")))
    sd = optimizer.state_dict()
    state: dict = {}
    for key, v in tensors.items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    for key, v in meta.pop("optimizer_scalars").items():
        pid, name = key.split(".", 1)
        state.setdefault(int(pid), {})[name] = v
    groups = meta.pop("param_groups")
    if len(groups) != len(sd["param_groups"]):
        raise ValueError(f"{path}: optimiser state has {len(groups)} parameter groups, expected "
                         f"{len(sd['param_groups'])}")
    n_params = sum(len(g["params"]) for g in sd["param_groups"])
    if state and max(state) >= n_params:
        raise ValueError(f"{path}: optimiser state for {max(state) + 1} parameters, model has {n_params}")
    for g, saved in zip(sd["param_groups"], groups):
        g.update(saved)
    sd["state"] = state
    optimizer.load_state_dict(sd)
    return meta


def replace_checkpoint(out: Path, write: Callable[[Path], None]) -> None:
    """``write(dir)`` a run's checkpoint into ``out``/last.tmp, then swap it in for ``out``/last (the
    previous one is ``last.old`` between the two renames, which resuming also reads)."""
    tmp, last, old = out / "last.tmp", out / "last", out / "last.old"
    shutil.rmtree(tmp, ignore_errors=True)
    write(tmp)
    shutil.rmtree(old, ignore_errors=True)
    if last.exists():
        last.rename(old)
    tmp.rename(last)
    shutil.rmtree(old, ignore_errors=True)


def append_log_row(path: Path, row: dict) -> None:
    """Append ``row`` to the CSV log ``path``, with a header when the file is new."""
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)
