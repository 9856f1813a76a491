import dataclasses

import pytest
import torch

from training.network import (
    PRESETS,
    NetworkConfig,
    PatchHeatmapNet,
    WideningError,
    heatmap_loss,
    multiply_accumulates,
    preset,
    widen_state_dict,
)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_output_shape_and_units(name: str) -> None:
    cfg = PRESETS[name]
    net = PatchHeatmapNet(cfg).eval()
    x = torch.randn(3, 3, cfg.patch_size, cfg.patch_size)
    with torch.no_grad():
        out = net(x)
        raw = net.forward_raw(x)
    assert out.shape == (3, 8, cfg.heatmap_size, cfg.heatmap_size)
    if cfg.output == "linear":
        torch.testing.assert_close(out * cfg.heatmap_size**2, raw)
    else:
        torch.testing.assert_close(out.sum(dim=(2, 3)), torch.ones(3, 8))


def test_softmax_output_is_a_distribution_per_corner() -> None:
    cfg = dataclasses.replace(PRESETS["cpu"], output="softmax")
    net = PatchHeatmapNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.randn(2, 3, 32, 32))
    assert float(out.min()) >= 0.0
    torch.testing.assert_close(out.sum(dim=(2, 3)), torch.ones(2, 8))


def test_paper_preset_is_the_papers_geometry() -> None:
    p = PRESETS["paper"]
    assert (p.patch_size, p.heatmap_size, p.heatmap_scale_px, p.sigma_px) == (32, 128, 1, 4.0)


def test_cpu_preset_reaches_128_px_each_way() -> None:
    c = PRESETS["cpu"]
    assert c.extent_px == 256
    assert c.grid.cell_to_offset([[0, 0]]).tolist() == [[-128.0, -128.0]]
    assert c.sigma_cells == pytest.approx(c.sigma_px / c.heatmap_scale_px)


def test_config_rejects_inconsistent_decoder() -> None:
    with pytest.raises(ValueError, match="seed_size"):
        NetworkConfig(preset="bad", heatmap_size=64, seed_size=4, up_channels=(8,))


def test_config_dict_round_trip_and_override() -> None:
    c = preset("cpu", sigma_px=6.0)
    assert c.sigma_px == 6.0
    assert NetworkConfig.from_dict(c.to_dict()) == c
    with pytest.raises(KeyError):
        preset("nope")


def test_least_squares_loss_is_zero_on_the_scaled_target_and_positive_elsewhere() -> None:
    cfg = PRESETS["cpu"]
    t = torch.rand(2, 8, 16, 16)
    t = t / t.sum(dim=(2, 3), keepdim=True) * 256
    assert float(heatmap_loss(cfg, t, t)) == pytest.approx(0.0, abs=1e-10)
    assert float(heatmap_loss(cfg, torch.zeros_like(t), t)) > 0


@pytest.mark.parametrize("output", ["linear", "softmax"])
def test_both_losses_prefer_the_average_of_ambiguous_targets(output: str) -> None:
    cfg = dataclasses.replace(PRESETS["cpu"], output=output)
    p1 = torch.zeros(1, 1, 4, 4)
    p1[0, 0, 0, 0] = 16.0  # scaled targets: one cell holds all the mass
    p2 = torch.zeros(1, 1, 4, 4)
    p2[0, 0, 3, 3] = 16.0
    mean = (p1 + p2) / 2

    def raw_of(scaled: torch.Tensor) -> torch.Tensor:
        return scaled if output == "linear" else torch.log(scaled / 16 + 1e-6)

    def expected_loss(scaled: torch.Tensor) -> float:
        return float(heatmap_loss(cfg, raw_of(scaled), p1) + heatmap_loss(cfg, raw_of(scaled), p2))

    assert expected_loss(mean) < expected_loss(p1)
    assert expected_loss(mean) < expected_loss(p2)


def test_features_decode_seam_composes_to_forward() -> None:
    cfg = dataclasses.replace(PRESETS["cpu"], conv_channels=(8, 8, 8), seed_channels=8, up_channels=(8, 8))
    net = PatchHeatmapNet(cfg).eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(net.decode(net.features(x)), net(x))
    assert multiply_accumulates(cfg) < multiply_accumulates(PRESETS["cpu"])


def test_direct_decoder_starts_as_bilinear_upsampling() -> None:
    cfg = PRESETS["cpu"]
    assert cfg.decoder == "direct"
    net = PatchHeatmapNet(cfg)
    coarse = torch.zeros(1, 8, cfg.seed_size, cfg.seed_size)
    coarse[0, :, 5, 7] = 1.0
    with torch.no_grad():
        fine = net.head(coarse)[0, 0]
    f = cfg.heatmap_size // cfg.seed_size
    assert fine.shape == (cfg.heatmap_size, cfg.heatmap_size)
    assert float(fine.sum()) == pytest.approx(f * f)  # bilinear spreads one coarse cell over f x f cells
    r, c = divmod(int(fine.argmax()), cfg.heatmap_size)
    assert abs(r - (5 * f + f / 2)) <= 1
    assert abs(c - (7 * f + f / 2)) <= 1


def test_config_rejects_direct_decoder_with_odd_factor() -> None:
    with pytest.raises(ValueError, match="even multiple"):
        NetworkConfig(preset="bad", decoder="direct", heatmap_size=48, seed_size=16)


def test_widened_network_computes_the_narrow_one_and_trains_its_new_units() -> None:
    torch.manual_seed(0)
    narrow = PatchHeatmapNet(preset("cpu", fc_sizes=(32, 24), conv_channels=(8, 16, 16)))
    wide = PatchHeatmapNet(preset("cpu", fc_sizes=(64, 48), conv_channels=(8, 16, 24)))
    wide.load_state_dict(widen_state_dict(narrow.state_dict(), wide))
    x = torch.randn(5, 3, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(wide(x), narrow(x), rtol=1e-5, atol=1e-9)
    loss = wide.forward_raw(x).square().mean()
    loss.backward()
    assert wide.fc3.weight.grad is not None
    assert wide.fc3.weight.grad[:, 24:].abs().sum() > 0


def test_widening_refuses_to_shrink() -> None:
    wide = PatchHeatmapNet(preset("cpu", fc_sizes=(64, 48)))
    narrow = PatchHeatmapNet(preset("cpu", fc_sizes=(32, 48)))
    with pytest.raises(WideningError, match="fc1"):
        widen_state_dict(wide.state_dict(), narrow)
