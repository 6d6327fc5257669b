"""Pose-head structure: shapes, the two variants, Grid-Motion's slot wiring, freezing, bad input."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError, OutOfRangeError
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.geometry import scene_scale
from diffwam_exec.posehead.grid_motion import GridMotion
from diffwam_exec.posehead.inputs import PoseHeadInputs
from diffwam_exec.posehead.layers import sinusoidal_embedding
from diffwam_exec.posehead.model import PoseHead, StateFusion, parameter_count_by_component
from diffwam_exec.posehead.synthetic import SyntheticTask

FLASH = PoseHeadConfig.flash().reduced()
DIFFWAM = PoseHeadConfig.diffwam().reduced()


def sample(config: PoseHeadConfig, batch: int = 2, seed: int = 0) -> PoseHeadInputs:
    return SyntheticTask(config, seed).sample(batch, torch.Generator().manual_seed(seed))[0]


OTHER_SIZES = dict(feature_grid_hw=(2, 5), geometry_grid_hw=(3, 2), pool_tokens_per_slot=3, decoder_blocks=1,
                   d_model=48, n_heads=6)


@pytest.mark.parametrize("config", [FLASH, DIFFWAM, PoseHeadConfig.flash().reduced(**OTHER_SIZES),
                                    PoseHeadConfig.diffwam().reduced(**OTHER_SIZES)],
                         ids=["flash", "diffwam", "flash-other-size", "diffwam-other-size"])
def test_forward_shapes_identity_first_and_rotations(config: PoseHeadConfig) -> None:
    torch.manual_seed(0)
    model = PoseHead(config)
    with torch.no_grad():  # perturb the zero-initialised heads so the outputs are not trivially identity
        model.heads.position.weight.normal_(std=0.1)
        model.heads.rotation.weight.normal_(std=0.5)
    out = model(sample(config))
    assert out.rotations.shape == (2, 39, 3, 3) and out.positions_m.shape == (2, 39, 3)
    assert out.rotation_6d.shape == (2, 38, 6) and out.poses().shape == (2, 39, 4, 4)
    assert torch.equal(out.rotations[:, 0], torch.eye(3).expand(2, 3, 3))
    assert torch.equal(out.positions_m[:, 0], torch.zeros(2, 3))
    gram = out.rotations.transpose(-1, -2) @ out.rotations
    assert torch.allclose(gram, torch.eye(3).expand_as(gram), atol=1e-5)
    assert torch.allclose(torch.linalg.det(out.rotations), torch.ones(2, 39), atol=1e-5)
    assert out.positions_m[:, 1:].abs().max() > 0
    np.testing.assert_allclose(out.time_offsets_s.numpy(), np.linspace(0, 5, 39))


def test_untrained_head_proposes_hovering() -> None:
    out = PoseHead(FLASH)(sample(FLASH))
    assert torch.equal(out.positions_m, torch.zeros(2, 39, 3))
    assert torch.allclose(out.rotations, torch.eye(3).expand(2, 39, 3, 3))


def test_the_variants_differ_only_in_the_schedule_states() -> None:
    assert PoseHeadConfig.flash().schedule_indices == (0,)
    assert PoseHeadConfig.diffwam().schedule_indices == (0, 1, 2, 3)
    assert replace(PoseHeadConfig.diffwam(), schedule_indices=(0,)) == PoseHeadConfig.flash()
    flash, full = PoseHead(FLASH), PoseHead(DIFFWAM)
    assert type(flash) is type(full)
    difference = {k: v["total"] for k, v in parameter_count_by_component(full).items()}
    for name, counts in parameter_count_by_component(flash).items():
        expected = difference[name] - (3 * DIFFWAM.d_model if name == "state_fusion" else 0)  # state embeddings
        assert counts["total"] == expected


def test_scene_scale_matches_numpy_median_clip_and_unit_default() -> None:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.01, 300.0, (5, 2, 3))
    valid = rng.uniform(size=(5, 2, 3)) > 0.4
    valid[3] = False  # no valid cell: unit scale
    valid[4] = False
    valid[4, 0, :2] = True
    depth[4, 0, :2] = [2.0, 6.0]  # even count: mean of the middle pair
    geometry = np.zeros((5, 2, 3, 8), dtype=np.float32)
    geometry[..., 6] = np.log(depth)
    geometry[..., 7] = valid
    ours = scene_scale(torch.from_numpy(geometry)).numpy()
    for b in range(5):
        expected = 1.0 if not valid[b].any() else np.clip(np.median(depth[b][valid[b]]), 0.1, 100.0)
        assert ours[b] == pytest.approx(expected, rel=1e-5)
    assert ours[4] == pytest.approx(4.0)


def test_grid_motion_reads_slots_u_minus_1_and_u_minus_4() -> None:
    torch.manual_seed(0)
    config = FLASH
    module = GridMotion(config).eval()
    cells, d = config.feature_cells, config.d_model
    grid = torch.randn(1, config.video_slots, cells, d)
    anchor, geometry = torch.randn(1, cells, d), torch.randn(1, config.geometry_cells, d)
    base = module(grid, anchor, geometry, config.geometry_grid_hw)

    def changed_slots(slot: int) -> set[int]:
        perturbed = grid.clone()
        perturbed[0, slot] += torch.randn(cells, d)
        out = module(perturbed, anchor, geometry, config.geometry_grid_hw)
        return {u for u in range(config.video_slots) if not torch.allclose(out[0, u], base[0, u], atol=1e-6)}

    assert changed_slots(5) == {5, 6, 9}
    assert changed_slots(0) == {0, 1, 2, 3, 4}  # max(0, u - lag) clamps to slot 0
    assert changed_slots(38) == {38}


def test_state_fusion_keeps_every_cell_in_place() -> None:
    torch.manual_seed(0)
    config = DIFFWAM
    fusion = StateFusion(config)
    states = torch.randn(1, config.n_states, config.video_slots, config.feature_cells, config.d_model)
    noise = torch.rand(1, config.n_states, config.video_slots)
    base = fusion(states, noise)
    perturbed = states.clone()
    perturbed[0, 2, 7, 5] += 1.0  # state 2, slot 7, cell 5
    diff = (fusion(perturbed, noise) - base).abs().amax(dim=-1)[0]
    assert diff[7, 5] > 0
    diff[7, 5] = 0
    assert diff.max() == 0


def test_front_end_and_factorized_blocks_are_frozen_by_default() -> None:
    model = PoseHead(FLASH)
    task = SyntheticTask(FLASH)
    inputs, rotations, positions = task.sample(2, torch.Generator().manual_seed(0))
    with torch.no_grad():
        model.heads.position.weight.normal_(std=0.1)
    out = model(inputs)
    (out.positions_m - positions).pow(2).mean().backward()
    # Flash's one state: the fusion's softmax is 1, so its frame query and q/k projections are inert.
    inert = ("state_fusion.frame_query", "state_fusion.attention.q_proj.", "state_fusion.attention.k_proj.")
    for name, parameter in model.named_parameters():
        frozen = name.startswith(("front_end.", "factorized.", *inert))
        assert parameter.requires_grad is not frozen, name
        if frozen:
            assert parameter.grad is None, name
    assert model.decoder.pose_queries.grad is not None and model.decoder.pose_queries.grad.abs().sum() > 0
    assert model.grid_motion.temporal_gate.grad.abs().sum() > 0
    unfrozen = PoseHead(replace(FLASH, frozen_blocks=()))
    assert all(p.requires_grad is (not n.startswith(inert)) for n, p in unfrozen.named_parameters())
    four_states = PoseHead(replace(PoseHeadConfig.diffwam().reduced(), frozen_blocks=()))
    assert all(p.requires_grad for p in four_states.parameters())


def test_bad_inputs_are_rejected_with_the_expected_shape() -> None:
    model = PoseHead(FLASH)
    good = sample(FLASH)
    with pytest.raises(InvalidSizeError, match=r"features: expected shape \(B, 1, 3, 39, 3, 4, 24\)"):
        model(replace(good, features=good.features[:, :, :, :38]))
    with pytest.raises(InvalidSizeError, match=r"anchor: expected shape \(2, 1, 3, 1, 3, 4, 24\)"):
        model(replace(good, anchor=good.anchor[:1]))
    with pytest.raises(InvalidSizeError, match=r"geometry: expected shape \(2, 2, 3, 8\)"):
        model(replace(good, geometry=good.geometry[..., :7]))
    with pytest.raises(InvalidSizeError, match="floating-point"):
        model(replace(good, noise_levels=good.noise_levels.to(torch.int64)))
    bad_geometry = good.geometry.clone()
    bad_geometry[1, 0, 2, 6] = float("inf")
    with pytest.raises(NonFiniteError, match=r"geometry: NaN or Inf at index \(1, 0, 2, 6\)"):
        model(replace(good, geometry=bad_geometry))
    with pytest.raises(OutOfRangeError, match="noise_levels"):
        model(replace(good, noise_levels=good.noise_levels + 2.0))


def test_config_rejects_inconsistent_sizes() -> None:
    with pytest.raises(InvalidArgumentError, match="divisible"):
        PoseHeadConfig(d_model=30, n_heads=4)
    with pytest.raises(InvalidArgumentError, match="video_slots"):
        PoseHeadConfig(video_slots=40)
    with pytest.raises(InvalidArgumentError, match="schedule_indices"):
        PoseHeadConfig(schedule_indices=())


def test_translations_scale_with_s0_as_eq_metric_head_says() -> None:
    """p = s0 (W_p q + b_p): the same queries at twice the scene scale give twice the positions,
    and the position equals s0 times the linear layer's output exactly."""
    from diffwam_exec.posehead.model import PoseHeads

    torch.manual_seed(0)
    heads = PoseHeads(FLASH)
    with torch.no_grad():
        heads.position.weight.normal_(std=0.2)
        heads.position.bias.normal_(std=0.2)
    queries = torch.randn(2, 38, FLASH.d_model)
    s0 = torch.tensor([0.7, 12.0])
    positions, rotation_6d = heads(queries, s0)
    positions_twice, rotation_6d_twice = heads(queries, 2 * s0)
    torch.testing.assert_close(positions_twice, 2 * positions)
    torch.testing.assert_close(rotation_6d_twice, rotation_6d)  # rotation does not depend on s0
    expected = s0[:, None, None] * (queries @ heads.position.weight.T + heads.position.bias)
    torch.testing.assert_close(positions, expected)
    # Through the whole model: the reported scene scale is the one the heads used.
    out = PoseHead(FLASH)(sample(FLASH))
    expected_s0 = scene_scale(sample(FLASH).geometry, FLASH.scene_scale_bounds_m)
    torch.testing.assert_close(out.scene_scale_m, expected_s0)


# The faster forward (each shortcut) against the straightforward formula it replaces, same weights.

def _double(module):
    torch.manual_seed(3)
    module = module.double()
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))  # away from the default init's symmetries
    return module


def test_front_end_per_state_blocks_equal_the_strided_tap_slices() -> None:
    from diffwam_exec.posehead.model import FrontEnd

    config = PoseHeadConfig.diffwam().reduced()
    front_end = _double(FrontEnd(config))
    h, w = config.feature_grid_hw
    hidden = torch.randn(2, config.n_states, config.n_taps, 5, h, w, config.backbone_channels, dtype=torch.float64)
    weights = torch.softmax(front_end.fusion_logits, dim=0)
    expected = sum(weights[tap] * front_end.projections[tap](front_end.norms[tap](hidden[:, :, tap]))
                   for tap in range(config.n_taps)).flatten(3, 4)
    torch.testing.assert_close(front_end(hidden), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("variant", ["flash", "diffwam"])
def test_state_fusion_with_its_query_projected_once_equals_the_per_cell_attention(variant: str) -> None:
    from diffwam_exec.posehead.model import StateFusion

    config = (PoseHeadConfig.flash() if variant == "flash" else PoseHeadConfig.diffwam()).reduced()
    fusion = _double(StateFusion(config))
    states = torch.randn(2, config.n_states, 4, config.feature_cells, config.d_model, dtype=torch.float64)
    noise = torch.rand(2, config.n_states, 4, dtype=torch.float64)
    got = fusion(states, noise)
    # The formula: the frame query expanded to every cell and attended over the S states.
    embedding = sinusoidal_embedding(1000.0 * noise, fusion.noise_dim)
    tokens = (states + fusion.state_embedding[None, :, None, None, :] + fusion.cell_embedding[None, None, None]
              + fusion.noise_mlp(embedding.double())[:, :, :, None, :])
    per_cell = fusion.norm(tokens).permute(0, 2, 3, 1, 4).reshape(-1, config.n_states, config.d_model)
    expected = fusion.attention(fusion.frame_query.expand(per_cell.shape[0], 1, -1), per_cell).view(got.shape)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)


def test_anchor_association_with_the_anchor_projected_once_equals_the_per_slot_attention() -> None:
    config = PoseHeadConfig.flash().reduced()
    motion = _double(GridMotion(config))
    batch, slots, cells, d = 2, config.video_slots, config.feature_cells, config.d_model
    grid = torch.randn(batch, slots, cells, d, dtype=torch.float64)
    anchor = torch.randn(batch, cells, d, dtype=torch.float64)
    geometry = torch.randn(batch, config.geometry_cells, d, dtype=torch.float64)
    got = motion.anchor_message(grid, anchor, geometry, config.geometry_grid_hw)
    # The formula: kappa and nu applied to the anchor repeated for every slot.
    geometry_map = geometry.transpose(1, 2).reshape(batch, d, *config.geometry_grid_hw)
    on_grid = torch.nn.functional.interpolate(geometry_map, size=config.feature_grid_hw, mode="bilinear",
                                              align_corners=False).flatten(2).transpose(1, 2)
    keys = motion.anchor_norm(anchor)
    values = torch.cat((keys, motion.anchor_geometry_norm(on_grid)), dim=-1)
    expected = motion.anchor_attention(motion.anchor_query_norm(grid).flatten(0, 1),
                                       keys.unsqueeze(1).expand(batch, slots, cells, d).flatten(0, 1),
                                       values.unsqueeze(1).expand(batch, slots, cells, 2 * d).flatten(0, 1))
    torch.testing.assert_close(got, expected.view(batch, slots, cells, d), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_the_finiteness_check_without_copies_still_finds_and_names_the_value(bad: float) -> None:
    from diffwam_exec.posehead.validation import check_finite

    for dtype in (torch.float32, torch.float16, torch.bfloat16):
        value = torch.randn(3, 4, 5).to(dtype)
        check_finite("features", value)
        value[2, 1, 3] = bad
        with pytest.raises(NonFiniteError, match=r"features: NaN or Inf at index \(2, 1, 3\)"):
            check_finite("features", value)
    check_finite("empty", torch.zeros(0))
    check_finite("integers", torch.arange(4))
