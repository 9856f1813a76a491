"""A model's training history: the phases it was trained through and their logs.

A run started with ``patchpose train --init`` continues earlier training. Its checkpoint records the
``--init`` path (``train["init"]``): another run's checkpoint (followed by :func:`training_phases`) or an
exported model directory, whose own history (its ``config.json`` ``phases`` and its logs) comes first. A
model directory is mutable (a later export replaces it), so :func:`snapshot_history` copies that history
into the new run's :data:`INIT_HISTORY_DIR` when the run starts, and :func:`inherited_history` reads the
copy, not the directory as it is at export time.

An exported model directory holds one log of each kind for all its phases (:func:`write_history_logs`):

* ``train_log.csv``: a leading ``phase`` column (1 = the oldest phase), then the columns of the runs'
  ``train_log.csv`` (:data:`training.loop.LOG_FIELDS`); the phases' rows concatenated, oldest phase first,
  each phase's rows in the order its run wrote them;
* ``val_log.jsonl``: each run's validation records, the same order, each with a ``"phase"`` key first.

Phases are numbered as in ``config.json``'s ``phases`` (a directory without that list is one phase). The
layout exported before this one, still read by :func:`exported_history` (old run snapshots hold it), kept
each earlier phase's logs as ``phase<k>_train_log.csv`` / ``phase<k>_val_log.jsonl`` and the last phase's
as ``train_log.csv`` / ``val_log.jsonl``, in the runs' own format.

In memory a history's logs are :data:`PhaseLogs` per phase number: each log's text as the phase's run
wrote it (the CSV with its header, one JSON record per line), as :func:`training.loop.logs_up_to` returns.
"""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from training.checkpoint import Checkpoint, load_checkpoint
from training.loop import TRAIN_LOG, VAL_LOG

CONFIG_FILE = "config.json"
RUN_LOGS = (TRAIN_LOG, VAL_LOG)
INIT_HISTORY_DIR = "init_history"
PHASE_FIELD = "phase"
OLD_PHASE_LOG = re.compile(r"phase(\d+)_(" + "|".join(re.escape(log) for log in RUN_LOGS) + r")")

PhaseLogs = dict[str, str]
"""One phase's logs: a log's file name (:data:`RUN_LOGS`) -> its text in the run's own format."""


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


def old_phase_logs(model_dir: Path) -> list[Path]:
    """The ``phase<k>_train_log.csv`` / ``phase<k>_val_log.jsonl`` files of the old layout in ``model_dir``."""
    return sorted(f for f in Path(model_dir).glob("phase*_*") if OLD_PHASE_LOG.fullmatch(f.name) and f.is_file())


def history_files(model_dir: Path) -> list[Path]:
    """The files of an exported model directory that make up its history: ``config.json`` and its logs.

    The logs of either layout: ``train_log.csv``, ``val_log.jsonl`` and any old-layout ``phase<k>_*`` logs.
    """
    logs = [f for f in (Path(model_dir) / log for log in RUN_LOGS) if f.is_file()]
    return [config_path(model_dir), *logs, *old_phase_logs(model_dir)]


def snapshot_history(model_dir: Path, run_dir: Path) -> Path:
    """Copy ``model_dir``'s history (:func:`history_files`) into ``run_dir/init_history``; returns that directory."""
    out = Path(run_dir) / INIT_HISTORY_DIR
    out.mkdir(parents=True, exist_ok=True)
    for f in history_files(model_dir):
        shutil.copyfile(f, out / f.name)
    return out


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _records(text: str, where: str) -> list[dict[str, Any]]:
    """The JSON objects of a validation log, one per non-empty line; :class:`LineageError` for another line."""
    out: list[dict[str, Any]] = []
    for n, ln in enumerate(_lines(text), start=1):
        try:
            record = json.loads(ln)
        except json.JSONDecodeError as exc:
            raise LineageError(f"{where}, record {n}: {exc}") from None
        if not isinstance(record, dict):
            raise LineageError(f"{where}, record {n}: not a JSON object")
        out.append(record)
    return out


def join_phase_logs(logs: Mapping[int, Mapping[str, str]]) -> dict[str, str]:
    """A model directory's logs (the module docstring's layout) from each phase's :data:`PhaseLogs`.

    A log is present when any phase has it. Phases are written in ascending order, records in their order;
    the CSV's header is ``phase`` and the union of the phases' columns in order of first appearance (a phase
    whose run did not log a column leaves it empty), the fields' text unchanged; each validation record is
    ``{"phase": k, **record}``. Line endings are ``\\n``, whatever the phases' logs had.
    """
    out: dict[str, str] = {}
    phases = sorted(logs)
    tables = {k: list(csv.DictReader(io.StringIO(logs[k][TRAIN_LOG]))) for k in phases if TRAIN_LOG in logs[k]}
    if tables:
        fields: dict[str, None] = {PHASE_FIELD: None}
        for k, rows in tables.items():
            header = next(csv.reader(io.StringIO(logs[k][TRAIN_LOG])), [])
            if PHASE_FIELD in header:
                raise LineageError(f"phase {k}'s {TRAIN_LOG} already has a {PHASE_FIELD!r} column")
            fields.update(dict.fromkeys(header))
            if any(None in row for row in rows):
                raise LineageError(f"phase {k}'s {TRAIN_LOG} has rows longer than its header")
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(fields), restval="", lineterminator="\n")
        writer.writeheader()
        for k, rows in tables.items():
            writer.writerows({PHASE_FIELD: str(k), **row} for row in rows)
        out[TRAIN_LOG] = buf.getvalue()
    records = {k: _records(logs[k][VAL_LOG], f"phase {k}'s {VAL_LOG}") for k in phases if VAL_LOG in logs[k]}
    if records:
        for k, recs in records.items():
            if any(PHASE_FIELD in r for r in recs):
                raise LineageError(f"phase {k}'s {VAL_LOG} already has {PHASE_FIELD!r} keys")
        out[VAL_LOG] = "".join(json.dumps({PHASE_FIELD: k, **r}) + "\n" for k, recs in records.items() for r in recs)
    return out


def _phase_number(value: Any, where: str) -> int:
    try:
        k = int(value)
    except (TypeError, ValueError):
        raise LineageError(f"{where}: {PHASE_FIELD} {value!r} is not a phase number") from None
    if k < 1:
        raise LineageError(f"{where}: {PHASE_FIELD} {k} is not a phase number (the oldest phase is 1)")
    return k


def split_phase_logs(logs: Mapping[str, str], where: str = "the logs") -> dict[int, PhaseLogs]:
    """The inverse of :func:`join_phase_logs`: each phase's :data:`PhaseLogs`, by ascending phase number.

    ``logs`` maps :data:`RUN_LOGS` names to the text of logs in this layout. A phase appears for a log when
    that log has records of it; its CSV has the columns some row of the phase fills, in the joined order.
    """
    out: dict[int, PhaseLogs] = {}
    if TRAIN_LOG in logs:
        reader = csv.DictReader(io.StringIO(logs[TRAIN_LOG]))
        fields = [f for f in reader.fieldnames or [] if f != PHASE_FIELD]
        by_phase: dict[int, list[dict[str, str]]] = {}
        for row in reader:
            k = _phase_number(row.pop(PHASE_FIELD, None), f"{where} ({TRAIN_LOG})")
            by_phase.setdefault(k, []).append(row)
        for k, rows in by_phase.items():
            used = [f for f in fields if any(row.get(f) for row in rows)]
            buf = io.StringIO()
            writer = csv.DictWriter(buf, fieldnames=used, extrasaction="ignore", lineterminator="\n")
            writer.writeheader()
            writer.writerows(rows)
            out.setdefault(k, {})[TRAIN_LOG] = buf.getvalue()
    if VAL_LOG in logs:
        texts: dict[int, list[str]] = {}
        for record in _records(logs[VAL_LOG], f"{where} ({VAL_LOG})"):
            k = _phase_number(record.pop(PHASE_FIELD, None), f"{where} ({VAL_LOG})")
            texts.setdefault(k, []).append(json.dumps(record) + "\n")
        for k, lines in texts.items():
            out.setdefault(k, {})[VAL_LOG] = "".join(lines)
    return dict(sorted(out.items()))


def is_joined(name: str, text: str) -> bool:
    """Whether the text of log ``name`` of a model directory is in the one-log layout (its phases marked)."""
    if name == TRAIN_LOG:
        header = next(csv.reader(io.StringIO(text)), [])
        return bool(header) and header[0] == PHASE_FIELD
    first = next(iter(_records(text, name)), None)
    return first is not None and PHASE_FIELD in first


def write_history_logs(out_dir: Path, logs: Mapping[int, Mapping[str, str]]) -> None:
    """Write ``logs`` (:data:`PhaseLogs` by phase number) into ``out_dir`` as :func:`join_phase_logs` joins them."""
    replace_logs(out_dir, join_phase_logs(logs))


def replace_logs(out_dir: Path, joined: Mapping[str, str]) -> None:
    """Make ``joined`` (a :data:`RUN_LOGS` name -> its text, :func:`join_phase_logs`) the logs of ``out_dir``.

    A log not in ``joined`` is removed, and so are old-layout ``phase<k>_*`` logs.
    """
    for f in old_phase_logs(out_dir):
        f.unlink()
    for name in RUN_LOGS:
        if name in joined:
            (Path(out_dir) / name).write_text(joined[name], newline="")
        else:
            (Path(out_dir) / name).unlink(missing_ok=True)


def exported_history(model_dir: Path) -> tuple[list[dict[str, Any]], dict[int, PhaseLogs]]:
    """The training phases an exported model directory records, oldest first, and each phase's logs.

    The phases are its ``config.json``'s ``phases`` (renumbered from 1), or the directory itself as one phase.
    The logs are read in either layout (the module docstring), each log on its own: a ``train_log.csv`` /
    ``val_log.jsonl`` whose phases are marked is split (:func:`split_phase_logs`); otherwise it is the last
    phase's, and the earlier phases' are the ``phase<k>_*`` files, their text as written. A log naming a phase
    the config does not list is a :class:`LineageError`.
    """
    model_dir = Path(model_dir)
    config = json.loads(config_path(model_dir).read_text())
    own = {"iterations": config["iterations"], "network": config["network"], "train": config["train"]}
    phases = [{**p, "phase": k} for k, p in enumerate(config.get("phases") or [own], start=1)]
    logs: dict[int, PhaseLogs] = {}
    for log in RUN_LOGS:
        path = model_dir / log
        text = path.read_bytes().decode() if path.is_file() else None
        if text is not None and is_joined(log, text):
            for k, phase_logs in split_phase_logs({log: text}, str(path)).items():
                logs.setdefault(k, {})[log] = phase_logs[log]
            continue
        for k in range(1, len(phases)):
            if (f := model_dir / f"phase{k}_{log}").is_file():
                logs.setdefault(k, {})[log] = f.read_bytes().decode()
        if text is not None:
            logs.setdefault(len(phases), {})[log] = text
    if logs and max(logs) > len(phases):
        raise LineageError(f"the logs of {model_dir} name phase {max(logs)}; its {CONFIG_FILE} lists {len(phases)}")
    return phases, dict(sorted(logs.items()))


def inherited_history(first_path: Path, first: Checkpoint) -> tuple[list[dict[str, Any]], dict[int, PhaseLogs]]:
    """The history a chain's oldest checkpoint ``first`` (read from ``first_path``) inherits from its ``--init``.

    Nothing when it started from scratch or from a checkpoint; when it started from a model directory, the
    snapshot its run took (:func:`snapshot_history`), or for a run older than snapshots the directory now
    (:func:`exported_history` of either).
    """
    snapshot = Path(first_path).parent / INIT_HISTORY_DIR
    if (snapshot / CONFIG_FILE).is_file():  # taken when the run started: the directory may have changed since
        return exported_history(snapshot)
    init = first.train.get("init")
    if isinstance(init, str) and Path(init).is_dir():
        return exported_history(Path(init))
    return [], {}
