"""training.step: precision, memory order and the fused optimiser change how a step runs, not what it computes."""

from __future__ import annotations

import pytest
import torch

from training.loop import TrainConfig
from training.network import PatchHeatmapNet, preset
from training.step import StepOptionError, StepOptions, adam, autocast, check_device, network_input
from training.train import step_loss

NET = preset("cpu", fc_sizes=(64, 64))
CPU = torch.device("cpu")


def _batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "patches": torch.randn(6, 3, NET.patch_size, NET.patch_size, generator=g),
        "targets_scaled": torch.rand(6, NET.num_corners, NET.heatmap_size, NET.heatmap_size, generator=g),
    }


def _trained(options: StepOptions, steps: int = 2) -> tuple[list[float], list[torch.Tensor]]:
    """The losses of ``steps`` steps from the seed-0 network, and its weights after them."""
    torch.manual_seed(0)
    net = PatchHeatmapNet(NET)
    opt = adam(net.parameters(), 1e-3, options)
    losses = []
    for k in range(steps):
        loss = step_loss(net.forward_raw, NET, _batch(k), options, CPU)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses, [p.detach().clone() for p in net.parameters()]


def test_unknown_precision_is_refused_by_the_options_and_the_train_config() -> None:
    with pytest.raises(StepOptionError, match="fp16"):
        StepOptions(precision="fp16")
    with pytest.raises(StepOptionError, match="fp16"):
        TrainConfig(precision="fp16")
    assert TrainConfig(precision="bf16", fused_adam=True).step_options == StepOptions("bf16", False, True)


def test_channels_last_input_is_in_that_order_and_the_default_is_untouched() -> None:
    x = _batch()["patches"]
    assert network_input(x, StepOptions(channels_last=True), CPU).is_contiguous(memory_format=torch.channels_last)
    assert not x.is_contiguous(memory_format=torch.channels_last)
    assert network_input(x, StepOptions(), CPU) is x


def test_channels_last_and_fused_adam_train_the_same_weights_as_the_plain_step() -> None:
    plain_losses, plain = _trained(StepOptions())
    fast_losses, fast = _trained(StepOptions(channels_last=True, fused_adam=True))
    assert fast_losses == pytest.approx(plain_losses, rel=1e-5)
    for a, b in zip(plain, fast, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)
    torch.manual_seed(0)
    initial = list(PatchHeatmapNet(NET).parameters())
    assert all(not torch.equal(a, p) for a, p in zip(plain, initial, strict=True))  # the steps moved every weight


def test_bf16_runs_the_forward_pass_in_bfloat16_and_the_loss_in_float32() -> None:
    net = PatchHeatmapNet(NET)
    x = _batch()["patches"]
    with autocast(StepOptions(precision="bf16"), CPU):
        assert net.forward_raw(x).dtype == torch.bfloat16
    with autocast(StepOptions(), CPU):
        assert net.forward_raw(x).dtype == torch.float32
    with torch.no_grad():
        bf16 = step_loss(net.forward_raw, NET, _batch(), StepOptions(precision="bf16"), CPU)
        fp32 = step_loss(net.forward_raw, NET, _batch(), StepOptions(), CPU)
    assert bf16.dtype == torch.float32
    assert float(bf16) == pytest.approx(float(fp32), rel=2e-2)
    assert float(bf16) != float(fp32)


def test_bf16_on_a_cuda_device_without_it_is_refused_and_fp32_is_not(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device: "Old GPU")
    with pytest.raises(StepOptionError, match="Old GPU has no bfloat16"):
        check_device(StepOptions(precision="bf16"), torch.device("cuda"))
    check_device(StepOptions(), torch.device("cuda"))
    check_device(StepOptions(precision="bf16"), CPU)
