"""training.loop: log truncation on resume, worker signal handling."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest

from training.loop import TRAIN_LOG, VAL_LOG, logs_up_to, truncate_logs, worker_init


def _write_logs(run: Path) -> None:
    run.mkdir(parents=True, exist_ok=True)
    (run / TRAIN_LOG).write_text("iteration,loss\n25,3.0\n50,2.0\n75,1.5\n100,1.0\n")
    (run / VAL_LOG).write_text("".join(json.dumps({"iteration": i, "x": i}) + "\n" for i in (50, 100)))


def test_resumed_logs_keep_one_record_per_iteration(tmp_path: Path) -> None:
    _write_logs(tmp_path)
    truncate_logs(tmp_path, 60)
    assert (tmp_path / TRAIN_LOG).read_text() == "iteration,loss\n25,3.0\n50,2.0\n"
    assert [json.loads(ln)["iteration"] for ln in (tmp_path / VAL_LOG).read_text().splitlines()] == [50]
    truncate_logs(tmp_path, 1000)  # nothing past the checkpoint: untouched
    assert (tmp_path / TRAIN_LOG).read_text() == "iteration,loss\n25,3.0\n50,2.0\n"


def test_logs_up_to_reads_only_existing_logs(tmp_path: Path) -> None:
    assert logs_up_to(tmp_path, 10) == {}
    _write_logs(tmp_path)
    (tmp_path / VAL_LOG).unlink()
    assert logs_up_to(tmp_path, 25) == {TRAIN_LOG: "iteration,loss\n25,3.0\n"}


def test_workers_leave_sigterm_to_the_main_process(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(signal, "signal", lambda sig, handler: calls.append((sig, handler)))
    monkeypatch.setattr("torch.set_num_threads", lambda n: None)  # keep this process's threads
    monkeypatch.setattr("cv2.setNumThreads", lambda n: None)
    calls: list[tuple[int, object]] = []
    worker_init(0)
    assert (signal.SIGTERM, signal.SIG_IGN) in calls
