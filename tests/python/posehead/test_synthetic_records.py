"""The synthetic records: trajectories are recoverable from the features, scale comes from the
geometry, and the generator is deterministic."""

import math

import numpy as np
import pytest

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.synthetic_records import (
    ALL_TASKS,
    FAMILIES,
    TASKS,
    SyntheticRecordConfig,
    SyntheticRecordGenerator,
    tap_gain,
)

GENERATOR = SyntheticRecordGenerator(SyntheticRecordConfig())


def numpy_scene_scale(geometry: np.ndarray) -> float:
    valid = geometry[..., 7] > 0.5
    return float(np.clip(np.median(np.exp(geometry[..., 6][valid])), 0.1, 100.0)) if valid.any() else 1.0


def oracle_decode(generator: SyntheticRecordGenerator, record) -> tuple[np.ndarray, np.ndarray]:
    """Positions (39, 3) m and yaw (39,) from the features alone, knowing the 'backbone' (encoders,
    carriers, markers): drop cells showing an object marker, fit alpha (r + E c) per cell by least
    squares on the anchor-subtracted features, average c over the clean cells, scale by s0."""
    s0 = numpy_scene_scale(record.geometry)
    state = len(record.schedule_indices) - 1  # the cleanest retained state
    codes = []
    for tap, block in enumerate(record.dit_blocks):
        basis = np.column_stack((generator.carriers[block], generator.encoders[block]))  # C x 6
        marker = generator.markers[block] / np.linalg.norm(generator.markers[block])
        residual = (record.features[state, tap] - record.anchor[state, tap]).reshape(39, -1, basis.shape[0])
        fit, *_ = np.linalg.lstsq(basis, residual.reshape(-1, basis.shape[0]).T, rcond=None)
        fit = fit.T.reshape(39, -1, 6)
        marked = np.abs(residual @ marker) > 0.15 * tap_gain(block) * np.linalg.norm(generator.markers[block])
        clean = (~marked) & (fit[..., 0] > 0.1)
        # fit = (alpha, alpha c): the ratio of sums over the clean cells weights them by alpha.
        # A slot whose every cell shows an object gives NaN here and is filled in below.
        with np.errstate(invalid="ignore", divide="ignore"):
            codes.append(np.where(clean[..., None], fit[..., 1:], 0.0).sum(1) / np.where(clean, fit[..., 0], 0.0).sum(1)[:, None])
    code = np.nanmean(np.stack(codes), axis=0) if not np.isnan(np.stack(codes)).all(0).any() else _fill(np.stack(codes))
    return s0 * code[:, :3], np.arctan2(code[:, 3], code[:, 4] + 1.0)


def _fill(codes: np.ndarray) -> np.ndarray:
    """Mean over taps, slots seen by no tap interpolated from their neighbours in time."""
    with np.errstate(invalid="ignore"):
        code = np.nanmean(codes, axis=0)
    seen = ~np.isnan(code[:, 0])
    slots = np.arange(code.shape[0])
    return np.stack([np.interp(slots, slots[seen], code[seen, i]) for i in range(code.shape[1])], -1)


def test_trajectories_are_recoverable_from_the_features_and_the_geometry() -> None:
    errors, spans, yaw_errors = [], [], []
    for scene_index in range(6):
        scene = GENERATOR.scene(scene_index)
        for record_index in range(4):
            record = GENERATOR.record(scene, scene_index, record_index)
            positions, yaw = oracle_decode(GENERATOR, record)
            reference = record.teacher_positions_m
            errors.append(np.sqrt(np.mean(np.sum((positions[1:] - reference[1:]) ** 2, -1))))
            spans.append(np.linalg.norm(reference[-1]) + 1e-9)
            reference_yaw = np.arctan2(record.teacher_rotations[:, 0, 2], record.teacher_rotations[:, 0, 0])
            yaw_errors.extend(np.abs(np.angle(np.exp(1j * (yaw[1:] - reference_yaw[1:])))))
    relative = np.array(errors) / np.maximum(np.array(spans), 1.0)
    # Hovering would be off by about the whole span (relative error ~0.5-1); decoding one slot at
    # a time, without smoothing, is limited by the noise and the objects' partial occlusions.
    assert np.median(relative) < 0.15, relative
    assert np.median(yaw_errors) < math.radians(2) and np.percentile(yaw_errors, 95) < math.radians(12)


def test_metric_scale_is_the_geometry_scale() -> None:
    for scene_index in range(8):
        scene = GENERATOR.scene(scene_index)
        record = GENERATOR.record(scene, scene_index, 0, task="forward")
        assert scene.scale_m == pytest.approx(numpy_scene_scale(record.geometry), rel=1e-6)
        low, high = (1.5, 5.0) if scene.environment == "indoor" else (6.0, 30.0)
        assert 0.7 * low < scene.scale_m < 1.5 * high
        # forward flight along z, in units of s0
        assert record.teacher_positions_m[-1, 2] / scene.scale_m == pytest.approx(
            record.teacher_positions_m[-1, 2] / numpy_scene_scale(record.geometry))
        assert np.allclose(record.teacher_positions_m[:, :2], 0.0)
        assert 0.2 * scene.scale_m - 1e-9 <= record.teacher_positions_m[-1, 2] <= 0.7 * scene.scale_m + 1e-9


def test_records_of_a_scene_share_its_geometry_and_differ_in_motion() -> None:
    scene = GENERATOR.scene(3)
    a, b = GENERATOR.record(scene, 3, 0), GENERATOR.record(scene, 3, 1)
    assert a.metadata.scene_id == b.metadata.scene_id == "scene-00003"
    np.testing.assert_array_equal(a.geometry, b.geometry)
    assert not np.allclose(a.teacher_positions_m, b.teacher_positions_m)
    again = GENERATOR.record(GENERATOR.scene(3), 3, 0)
    np.testing.assert_array_equal(again.features, a.features)  # deterministic


def test_every_task_gives_a_valid_trajectory_starting_at_the_identity() -> None:
    scene = GENERATOR.scene(0)
    for index, task in enumerate(ALL_TASKS):
        record = GENERATOR.record(scene, 0, index, task=task)
        family = next(f for f, tasks in TASKS.items() if task in tasks)
        assert record.metadata.family == family and record.metadata.task == task and record.metadata.instruction
        rotations = record.teacher_rotations
        np.testing.assert_allclose(np.einsum("tji,tjk->tik", rotations, rotations), np.broadcast_to(np.eye(3), rotations.shape), atol=1e-12)
        np.testing.assert_array_equal(record.teacher_positions_m[0], 0.0)
        # Level flight: the yaw axis is the camera's down axis, so rotations keep y fixed.
        np.testing.assert_allclose(rotations[:, :, 1], np.broadcast_to([0.0, 1.0, 0.0], (39, 3)), atol=1e-12)
        moved = np.linalg.norm(record.teacher_positions_m[-1]) + abs(np.arctan2(rotations[-1, 0, 2], rotations[-1, 0, 0]))
        assert moved > 0.05, task
    orbit = GENERATOR.record(scene, 0, 99, task="orbit")
    # An orbit keeps facing its centre: every pose's optical axis passes through one point (the
    # least-squares intersection of the 39 rays), which lies ahead of the start.
    axes, origins = orbit.teacher_rotations[:, :, 2], orbit.teacher_positions_m
    projectors = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    centre = np.linalg.solve(projectors.sum(0), np.einsum("tij,tj->i", projectors, origins))
    miss = np.linalg.norm(np.einsum("tij,tj->ti", projectors, centre - origins), axis=-1)
    assert miss.max() < 1e-9 * scene.scale_m and centre[2] > 0.3 * scene.scale_m


def test_later_schedule_states_are_cleaner_and_taps_differ() -> None:
    generator = SyntheticRecordGenerator(SyntheticRecordConfig(dit_blocks=(5, 25), schedule_indices=(0, 3)))
    record = generator.record(generator.scene(1), 1, 0)
    np.testing.assert_allclose(record.noise_levels[:, 0], [1.0, 0.25])
    spread = [np.std(record.features[s, 0] - record.features[1 - s, 0]) for s in (0, 1)]
    assert spread[0] > 0
    assert tap_gain(5) < 0.45 < tap_gain(25)
    # Both taps see the same motion through different encoders.
    assert not np.allclose(record.features[0, 0], record.features[0, 1])


def test_family_mix_and_bad_configs() -> None:
    families = [r.metadata.family for r in GENERATOR.records(scenes=10, records_per_scene=10)]
    counts = {f: families.count(f) for f in FAMILIES}
    assert all(counts[f] > 5 for f in FAMILIES), counts
    with pytest.raises(InvalidArgumentError, match="schedule_indices"):
        SyntheticRecordConfig(schedule_indices=(4,))
    with pytest.raises(InvalidArgumentError, match="backbone_channels"):
        SyntheticRecordConfig(backbone_channels=4)
    with pytest.raises(InvalidArgumentError, match="unknown task"):
        GENERATOR.record(GENERATOR.scene(0), 0, 0, task="backflip")
