import dataclasses

import pytest
import torch

from training.network import PRESETS, NetworkConfig, PatchHeatmapNet, heatmap_loss, multiply_accumulates, preset


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_output_shape_and_units(name: str) -> None:
    cfg = PRESETS[name]
    net = PatchHeatmapNet(cfg).eval()
    x = torch.randn(3, 3, cfg.patch_size, cfg.patch_size)
    with torch.no_grad():
        out = net(x)
        scaled = net.forward_scaled(x)
    assert out.shape == (3, 8, cfg.heatmap_size, cfg.heatmap_size)
    torch.testing.assert_close(out * cfg.heatmap_size**2, scaled)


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


def test_loss_is_zero_on_the_scaled_target_and_positive_elsewhere() -> None:
    t = torch.rand(2, 8, 16, 16)
    t = t / t.sum(dim=(2, 3), keepdim=True)
    assert float(heatmap_loss(t * 256, t)) == pytest.approx(0.0, abs=1e-10)
    assert float(heatmap_loss(torch.zeros_like(t), t)) > 0


def test_features_decode_seam_composes_to_forward() -> None:
    cfg = dataclasses.replace(PRESETS["cpu"], conv_channels=(8, 8, 8), seed_channels=8, up_channels=(8, 8))
    net = PatchHeatmapNet(cfg).eval()
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        torch.testing.assert_close(net.decode(net.features(x)), net(x))
    assert multiply_accumulates(cfg) < multiply_accumulates(PRESETS["cpu"])
