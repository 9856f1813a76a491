"""Two DDP processes on the CPU (gloo) train a few steps from the same entry point; replicas must agree."""

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from training.train import main

from .fake_bop import OBJ_ID, write_fake_bop

STEPS = 3


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, root: str, out: str, dump: str) -> None:
    os.environ.update(
        {"MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), "WORLD_SIZE": str(world), "RANK": str(rank),
         "LOCAL_RANK": str(rank)}
    )  # fmt: skip
    import training.train as train_mod

    original = train_mod.run_training

    def run_and_dump(*args, **kwargs):  # type: ignore[no-untyped-def]
        ckpt = original(*args, **kwargs)
        torch.save(ckpt.model, Path(dump) / f"rank{rank}.pt")
        return ckpt

    train_mod.run_training = run_and_dump
    args = [
        "--dataset", root, "--object", str(OBJ_ID), "--out", out, "--iterations", str(STEPS),
        "--batch-size", "8", "--frames-per-batch", "2", "--val-images", "0", "--workers", "0",
        "--threads", "1", "--no-progress", "--seed", "0",
    ]  # fmt: skip
    if main(args) != 0:
        raise RuntimeError(f"rank {rank} failed")


@pytest.mark.slow
def test_two_cpu_replicas_stay_identical(tmp_path: Path) -> None:
    root = write_fake_bop(tmp_path / "bop", n_train=4, n_test=1)
    dump = tmp_path / "dump"
    dump.mkdir()
    mp.spawn(_worker, args=(2, _free_port(), str(root), str(tmp_path / "run"), str(dump)), nprocs=2, join=True)
    w0 = torch.load(dump / "rank0.pt", weights_only=True)
    w1 = torch.load(dump / "rank1.pt", weights_only=True)
    assert w0.keys() == w1.keys()
    for k in w0:
        torch.testing.assert_close(w0[k], w1[k], rtol=0, atol=0)
    ckpt = torch.load(tmp_path / "run" / "ckpt.pt", weights_only=True)
    assert ckpt["iteration"] == STEPS
    assert ckpt["train"]["world_size"] == 2
    for k in w0:  # rank 0's checkpoint holds the replicas' weights
        torch.testing.assert_close(ckpt["model"][k], w0[k], rtol=0, atol=0)
