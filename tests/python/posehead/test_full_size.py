"""The full-size heads: parameter count by component against an independent tally, and one
Flash forward on native-size feature tensors (batch 1, ~10 s on 2 CPU cores)."""

import runpy
from pathlib import Path

import pytest
import torch

from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.inputs import PoseHeadInputs
from diffwam_exec.posehead.model import PoseHead, parameter_count_by_component

TOOL = Path(__file__).resolve().parents[3] / "tools" / "posehead_params.py"


def lin(i: int, o: int) -> int:
    return i * o + o


def expected_counts(c: PoseHeadConfig) -> dict[str, int]:
    d, ffn_width = c.d_model, c.d_ffn
    ln = 2 * d
    attn = 4 * lin(d, d)
    ffn = ln + lin(d, ffn_width) + lin(ffn_width, d)
    return {
        "front_end": c.n_taps * (2 * c.backbone_channels + lin(c.backbone_channels, d)) + c.n_taps,
        "state_fusion": c.n_states * d + c.feature_cells * d + lin(c.noise_embedding_dim, d) + lin(d, d) + d + ln + attn,
        "factorized": c.video_slots * d + c.factorized_blocks * (2 * ln + 2 * attn + ffn),
        "grid_motion": len(c.temporal_lags) * d + 5 * ln + attn + ffn + (3 * lin(d, d) + lin(2 * d, d)) + 2 * c.video_slots * d,
        "memory_pool": c.pool_tokens_per_slot * d + ln + attn + c.memory_tokens * d,
        "geometry_encoder": lin(8, d) + lin(d, d) + lin(21, d) + c.geometry_cells * d,
        "decoder": c.future_poses * d + c.decoder_blocks * (5 * ln + 3 * attn + ffn) + ln,
        "heads": lin(d, 3) + lin(d, 6),
    }


@pytest.fixture(scope="module")
def flash_model() -> PoseHead:
    return PoseHead(PoseHeadConfig.flash()).eval()


def test_full_size_parameter_counts(flash_model: PoseHead) -> None:
    for model in (flash_model, PoseHead(PoseHeadConfig.diffwam())):
        counts = parameter_count_by_component(model)
        assert {k: v["total"] for k, v in counts.items()} == expected_counts(model.config)
        total = sum(v["total"] for v in counts.values())
        assert total == sum(p.numel() for p in model.parameters())  # the components cover the model
        assert abs(total - 72e6) / 72e6 < 0.05  # the paper's "about 72M"
        frozen = counts["front_end"]["total"] + counts["factorized"]["total"]
        if model.config.n_states == 1:  # Flash: the fusion's frame query and q/k projections have no effect
            d = model.config.d_model
            frozen += d + 2 * (d * d + d)
        assert sum(v["trainable"] for v in counts.values()) == total - frozen


@pytest.mark.e2e
def test_full_size_flash_forward_on_native_feature_tensors(flash_model: PoseHead) -> None:
    c = flash_model.config
    h, w = c.feature_grid_hw
    generator = torch.Generator().manual_seed(0)
    geometry = torch.zeros(1, *c.geometry_grid_hw, 8)
    geometry[..., 6], geometry[..., 7] = 1.5, 1.0
    inputs = PoseHeadInputs(
        features=torch.randn(1, 1, 3, 39, h, w, 5376, generator=generator),
        anchor=torch.randn(1, 1, 3, 1, h, w, 5376, generator=generator),
        noise_levels=torch.ones(1, 1, 39),
        geometry=geometry,
    )
    with torch.no_grad():
        out = flash_model(inputs)
    assert out.rotations.shape == (1, 39, 3, 3) and out.positions_m.shape == (1, 39, 3)
    assert torch.isfinite(out.rotations).all() and torch.isfinite(out.positions_m).all()
    assert out.scene_scale_m.item() == pytest.approx(torch.exp(torch.tensor(1.5)).item())


def test_params_tool_formats_every_component() -> None:
    tool = runpy.run_path(str(TOOL))
    reduced = {"DiffWAM": PoseHeadConfig.diffwam().reduced(), "DiffWAM-Flash": PoseHeadConfig.flash().reduced()}
    table = tool["count_table"](reduced)
    text = tool["format_table"](table, markdown=True)
    for variant, config in reduced.items():
        expected = expected_counts(config)
        assert {k: v["total"] for k, v in table[variant].items()} == expected
        assert f"{sum(expected.values()):,}" in text
    assert text.count("\n") == 2 + len(expected)
