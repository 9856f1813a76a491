"""A model's training history: the phases it was trained through and their logs.

A run started with ``patchpose train --init`` continues earlier training. Its checkpoint records the
``--init`` path (``train["init"]``): another run's checkpoint (followed by :func:`training_phases`) or an
exported model directory, whose own history (its ``config.json`` ``phases`` and ``phase<k>_*`` logs) comes
first. A model directory is mutable (a later export replaces it), so :func:`snapshot_history` copies that
history into the new run's :data:`INIT_HISTORY_DIR` when the run starts, and :func:`inherited_history`
reads the copy, not the directory as it is at export time.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from training.checkpoint import Checkpoint, load_checkpoint
from training.loop import TRAIN_LOG, VAL_LOG

CONFIG_FILE = "config.json"
RUN_LOGS = (TRAIN_LOG, VAL_LOG)
INIT_HISTORY_DIR = "init_history"


class LineageError(RuntimeError):
    """A training history cannot be read (a loop of ``--init`` checkpoints, a directory without its config)."""


def training_phases(ckpt_path: Path, ckpt: Checkpoint) -> list[tuple[Path, Checkpoint]]:
    """The checkpoints a model was trained through, oldest first, ending with ``ckpt`` (read from ``ckpt_path``).

    Follows ``train["init"]`` (the ``--init`` checkpoint of a run) as long as those files exist.
    """
    chain = [(Path(ckpt_path), ckpt)]
    while (parent := chain[-1][1].train.get("init")) and Path(parent).is_file():
        if any(Path(parent).resolve() == p.resolve() for p, _ in chain):
            raise LineageError(f"the --init chain of {ckpt_path} loops through {parent}")
        chain.append((Path(parent), load_checkpoint(Path(parent))))
    return chain[::-1]


def config_path(model_dir: Path) -> Path:
    """The ``config.json`` of an exported model directory; :class:`LineageError` when it has none."""
    path = Path(model_dir) / CONFIG_FILE
    if not path.is_file():
        raise LineageError(f"the --init model directory {model_dir} has no {CONFIG_FILE}")
    return path


def history_files(model_dir: Path) -> list[Path]:
    """The files of an exported model directory that make up its history: ``config.json`` and its logs."""
    logs = [Path(model_dir) / log for log in RUN_LOGS] + sorted(Path(model_dir).glob("phase*_*"))
    return [config_path(model_dir)] + [f for f in logs if f.is_file() and f.name.endswith(RUN_LOGS)]


def snapshot_history(model_dir: Path, run_dir: Path) -> Path:
    """Copy ``model_dir``'s history (:func:`history_files`) into ``run_dir/init_history``; returns that directory."""
    out = Path(run_dir) / INIT_HISTORY_DIR
    out.mkdir(parents=True, exist_ok=True)
    for f in history_files(model_dir):
        shutil.copyfile(f, out / f.name)
    return out


def exported_history(model_dir: Path) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The training phases an exported model directory records, oldest first, and its logs as phase logs.

    The phases are its ``config.json``'s ``phases`` (renumbered from 1), or the directory itself as one phase;
    the logs map ``phase<k>_<log>`` to text: its own ``phase<k>_*`` files, and its ``train_log.csv`` /
    ``val_log.jsonl`` as those of its last phase, verbatim (line endings kept: a log appended to by a resumed
    run on another system may mix them).
    """
    config = json.loads(config_path(model_dir).read_text())
    own = {"iterations": config["iterations"], "network": config["network"], "train": config["train"]}
    phases = [{**p, "phase": k} for k, p in enumerate(config.get("phases") or [own], start=1)]
    logs: dict[str, str] = {}
    for log in RUN_LOGS:
        for k in range(1, len(phases)):
            if (f := Path(model_dir) / f"phase{k}_{log}").is_file():
                logs[f.name] = f.read_bytes().decode()
        if (f := Path(model_dir) / log).is_file():
            logs[f"phase{len(phases)}_{log}"] = f.read_bytes().decode()
    return phases, logs


def inherited_history(first_path: Path, first: Checkpoint) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """The history a chain's oldest checkpoint ``first`` (read from ``first_path``) inherits from its ``--init``.

    Nothing when it started from scratch or from a checkpoint; when it started from a model directory, the
    snapshot its run took (:func:`snapshot_history`), or for a run older than snapshots the directory now.
    """
    snapshot = Path(first_path).parent / INIT_HISTORY_DIR
    if (snapshot / CONFIG_FILE).is_file():  # taken when the run started: the directory may have changed since
        return exported_history(snapshot)
    init = first.train.get("init")
    if isinstance(init, str) and Path(init).is_dir():
        return exported_history(Path(init))
    return [], {}
