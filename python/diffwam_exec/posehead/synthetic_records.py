"""Synthetic distillation records whose trajectories are recoverable from the features.

A stand-in for the frozen video backbone, MoGe2 and the pi^3 teacher, for CPU training and tests.
It is built so that learning is measurable: the motion is written into the features as
structure on the grid that a readout has to find, track and scale, with clutter around it.

Scenes (``scene_id`` = ``"scene-NNNNN"``, the split key): indoor or outdoor (each half of the
scenes), a plane in front of the camera at depth s (log-uniform, 1.5-5 m indoors, 6-30 m
outdoors) tilted about the camera x axis, a per-scene background pattern, and MoGe2-like first-
frame geometry of that plane on the H_g x W_g grid (a random cell may be invalid); the scene
scale s0 is the head's (the clipped median valid depth).

Trajectories (``TASKS``, by family as in the paper's benchmark): level flight with yaw about the
camera y (down) axis, written in units of s0 and multiplied by s0, so the metric scale comes from
the geometry alone. 39 poses ``Cn_T_Ck`` at uniform offsets over 5 s, the identity first.

Features of slot u (the backbone's prediction of the frame at delta_u), DiT block b, state k, cell j
at normalised image position x_j:

    Z = g(b) [ v_uj e_uj (r_b + E_b c_u) + sum_o occ_o,uj (marker_b + E_b c^o_u) ] + A_b(j) + n_k

* camera motion, laid on the whole grid: the code ``c_u = (p_u / s0, sin psi_u, cos psi_u - 1)`` of
  pose u through a fixed random encoder E_b (C x 5) on a carrier r_b, with a strength ``e_uj`` in
  [0.3, 1] given by the scene's texture sampled where cell j's content was before the motion (the
  texture moves across the grid with the camera's image shift: textured cells show motion
  better, and the carrier shows how strongly, so the code's scale stays recoverable);
* distractors: ``distractors`` independently moving objects, each occluding the cells it covers
  (``occ``, ``v = prod_o (1 - occ_o)`` is what stays visible) and carrying a marker and the code
  of an unrelated trajectory through the same encoder, so a readout that averages every cell is
  pulled towards the objects' motion and one that recognises and ignores them is not;
* background ``A_b(j)``: the scene's pattern, the same in every slot and in the anchor;
* noise ``n_k`` with standard deviation ``noise_std (1 - k / 4)``: later schedule states are
  cleaner (``noise_levels = 1 - k / 4``), so retaining more evaluations helps;
* ``g(b)``: tap gain, peaked at mid-to-deep blocks (``tap_gain``), so the tap choice matters.

The anchor is the clean first frame: the background and the objects where they start. The
trajectory is recoverable up to the noise: in each slot, take the cells without an object marker,
fit ``alpha (r_b + E_b c)`` to them, multiply the position part of c by s0 (``SyntheticRecordGenerator.code``;
``tests/python/posehead/test_synthetic_records.py`` decodes records this way).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.config import GEOMETRY_CHANNELS, PoseHeadConfig
from diffwam_exec.posehead.records import PoseRecord, RecordMetadata

CODE_DIM = 5
SCHEDULE_LENGTH = 4
"""States k = 0..3 of the video schedule the generator models (noise level 1 - k/4)."""
IMAGE_HALF_EXTENT = (0.5, 0.3)
"""Normalised image coordinates of the grid: x in [-0.5, 0.5] (columns), y in [-0.3, 0.3] (rows)."""
SCALE_RANGE_M = {"indoor": (1.5, 5.0), "outdoor": (6.0, 30.0)}

FAMILIES = ("basic_motion", "object_interaction", "spatial_navigation", "scene_understanding")
TASKS: dict[str, tuple[str, ...]] = {
    "basic_motion": ("forward", "lateral", "vertical", "rotate", "forward_turn"),
    "object_interaction": ("orbit", "approach"),
    "spatial_navigation": ("pass_through",),
    "scene_understanding": ("path_following",),
}
FAMILY_WEIGHTS = (0.25, 0.35, 0.2, 0.2)
ALL_TASKS = tuple(task for tasks in TASKS.values() for task in tasks)


def tap_gain(block: int) -> float:
    """Signal gain of DiT block ``block``: 0.3 for early blocks rising to 1 around block 30."""
    return 0.3 + 0.7 * math.exp(-(((block - 30.0) / 12.0) ** 2))


def yaw_matrices(yaw_rad: np.ndarray) -> np.ndarray:
    """(N,) -> (N, 3, 3) rotations about the camera y (down) axis; yaw > 0 turns z towards +x."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    rotations = np.zeros(yaw_rad.shape + (3, 3))
    rotations[..., 0, 0], rotations[..., 0, 2] = c, s
    rotations[..., 1, 1] = 1.0
    rotations[..., 2, 0], rotations[..., 2, 2] = -s, c
    return rotations


def _smootherstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def _integrate_heading(tau: np.ndarray, yaw: np.ndarray, speed: float, climb: float = 0.0) -> np.ndarray:
    """Positions (N, 3) of flight at ``speed`` (units per horizon) along the heading ``yaw(tau)``."""
    mid_yaw = 0.5 * (yaw[1:] + yaw[:-1])
    step = np.diff(tau)[:, None] * np.stack((speed * np.sin(mid_yaw), np.full_like(mid_yaw, climb),
                                             speed * np.cos(mid_yaw)), -1)
    return np.vstack((np.zeros(3), np.cumsum(step, axis=0)))


@dataclass(frozen=True)
class Trajectory:
    """Normalised trajectory: positions in units of s0 (camera frame RDF), yaw in rad."""

    task: str
    positions: np.ndarray
    yaw_rad: np.ndarray
    instruction: str


def make_trajectory(task: str, tau: np.ndarray, rng: np.random.Generator) -> Trajectory:
    """A trajectory of ``task`` at normalised times ``tau`` (0..1), in units of the scene scale."""
    side = rng.choice((-1.0, 1.0))
    side_word = "left" if side < 0 else "right"
    zeros = np.zeros_like(tau)
    if task == "forward":
        speed = rng.uniform(0.2, 0.7)
        return Trajectory(task, np.outer(tau, [0.0, 0.0, speed]), zeros, "Fly forward for 5 seconds")
    if task == "lateral":
        speed = rng.uniform(0.15, 0.45)
        return Trajectory(task, np.outer(tau, [side * speed, 0.0, 0.0]), zeros, f"Move {side_word} without turning")
    if task == "vertical":
        speed = rng.uniform(0.1, 0.3)
        up = rng.choice((-1.0, 1.0))
        word = "upwards" if up < 0 else "downwards"
        return Trajectory(task, np.outer(tau, [0.0, up * speed, 0.0]), zeros, f"Move {word}")
    if task == "rotate":
        angle = side * rng.uniform(math.pi / 8, math.pi / 3)
        return Trajectory(task, np.zeros((tau.size, 3)), angle * tau,
                          f"Rotate {abs(math.degrees(angle)):.0f} degrees {side_word} in place")
    if task == "forward_turn":
        yaw = side * rng.uniform(math.pi / 8, math.pi / 3) * _smootherstep(tau)
        return Trajectory(task, _integrate_heading(tau, yaw, rng.uniform(0.2, 0.5)), yaw,
                          f"Move to the {side_word} and face that direction")
    if task == "orbit":
        radius = rng.uniform(0.4, 0.8)
        sweep = side * rng.uniform(math.pi / 4, math.pi / 2)
        theta = sweep * tau
        positions = np.stack((-radius * np.sin(theta), zeros, radius - radius * np.cos(theta)), -1)
        # Facing the centre (0, 0, radius): the direction to it is (sin theta, 0, cos theta).
        return Trajectory(task, positions, theta,
                          f"Circle around the object ahead, moving {'left' if side > 0 else 'right'}")
    if task == "approach":
        target = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.05, 0.15), rng.uniform(0.6, 1.0)])
        reach = rng.uniform(0.5, 0.8) * _smootherstep(np.clip(tau * 1.2, 0.0, 1.0))
        heading = math.atan2(target[0], target[2])
        return Trajectory(task, np.outer(reach, target), heading * _smootherstep(tau), "Navigate to the object")
    if task == "pass_through":
        speed, offset = rng.uniform(0.3, 0.6), side * rng.uniform(0.1, 0.25)
        lateral = offset * np.sin(math.pi * tau) ** 2
        positions = np.stack((lateral, zeros, speed * tau), -1)
        slope = offset * math.pi * np.sin(2 * math.pi * tau) / speed
        return Trajectory(task, positions, np.arctan(slope),
                          f"Pass through the opening on the {side_word}")
    if task == "path_following":
        yaw = side * rng.uniform(0.05, 0.35) * tau
        climb = rng.uniform(-0.05, 0.05)
        return Trajectory(task, _integrate_heading(tau, yaw, rng.uniform(0.3, 0.7), climb), yaw,
                          "Keep flying along the path")
    raise InvalidArgumentError(f"unknown task {task!r}; known: {ALL_TASKS}")


@dataclass(frozen=True)
class SyntheticRecordConfig:
    """Layout and difficulty of the generated records."""

    feature_grid_hw: tuple[int, int] = (3, 4)
    geometry_grid_hw: tuple[int, int] = (2, 3)
    backbone_channels: int = 24
    dit_blocks: tuple[int, ...] = (15, 25, 35)
    schedule_indices: tuple[int, ...] = (0, 1, 2, 3)
    video_slots: int = 39
    horizon_s: float = 5.0
    noise_std: float = 0.15
    """Feature noise of state k = 0 (relative to unit-scale codes)."""
    background_std: float = 0.5
    distractors: int = 3
    """Independently moving objects per record."""
    object_width: float = 0.15
    """An object's extent (Gaussian standard deviation) in normalised image units (the grid spans 1.0 x 0.6)."""
    seed: int = 0
    """Seeds the fixed encoders and markers (the 'backbone'); scenes and records have their own."""

    def __post_init__(self) -> None:
        if self.backbone_channels < CODE_DIM + 1:
            raise InvalidArgumentError(f"backbone_channels must be >= {CODE_DIM + 1}, got {self.backbone_channels}")
        if not self.schedule_indices or any(k < 0 or k >= SCHEDULE_LENGTH for k in self.schedule_indices):
            raise InvalidArgumentError(f"schedule_indices must be in 0..{SCHEDULE_LENGTH - 1}, got {self.schedule_indices}")
        if not self.dit_blocks or any(b < 0 for b in self.dit_blocks):
            raise InvalidArgumentError(f"dit_blocks must be non-empty zero-based block numbers, got {self.dit_blocks}")
        if self.video_slots < 2 or min(self.feature_grid_hw) < 1 or min(self.geometry_grid_hw) < 1:
            raise InvalidArgumentError("video_slots must be >= 2 and the grids at least 1 x 1")
        for name in ("noise_std", "background_std", "object_width"):
            if not getattr(self, name) >= 0:
                raise InvalidArgumentError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.distractors < 0:
            raise InvalidArgumentError(f"distractors must be >= 0, got {self.distractors}")

    @classmethod
    def for_head(cls, config: PoseHeadConfig, **overrides: object) -> "SyntheticRecordConfig":
        """Records a head of ``config`` can read (same grids, channels, slots, taps and states)."""
        values: dict[str, object] = dict(
            feature_grid_hw=config.feature_grid_hw, geometry_grid_hw=config.geometry_grid_hw,
            backbone_channels=config.backbone_channels, dit_blocks=config.dit_blocks,
            schedule_indices=config.schedule_indices, video_slots=config.video_slots, horizon_s=config.horizon_s)
        values.update(overrides)
        return cls(**values)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Scene:
    scene_id: str
    environment: str
    scale_m: float
    """s0 of the geometry grid (what the head computes), metres."""
    geometry: np.ndarray
    background: np.ndarray
    """(L, H_z, W_z, C) per tap."""


def _cell_centres(hw: tuple[int, int]) -> np.ndarray:
    """(H, W, 2) normalised image coordinates (x right, y down) of the cell centres."""
    h, w = hw
    hx, hy = IMAGE_HALF_EXTENT
    xs = (np.arange(w) + 0.5) / w * 2 * hx - hx
    ys = (np.arange(h) + 0.5) / h * 2 * hy - hy
    return np.stack(np.meshgrid(xs, ys, indexing="xy"), -1)


def _signed_log(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.log1p(np.abs(x))


class SyntheticRecordGenerator:
    """Deterministic: a record depends only on the config, its scene index and its record index."""

    def __init__(self, config: SyntheticRecordConfig | None = None) -> None:
        self.config = config or SyntheticRecordConfig()
        c = self.config
        rng = np.random.default_rng([c.seed, 7919])
        channels = c.backbone_channels
        # One encoder and marker per DiT block, drawn from the block number: a tap's features do
        # not depend on which other taps are stored.
        self.encoders = {}
        self.markers = {}
        self.carriers = {}
        for block in c.dit_blocks:
            block_rng = np.random.default_rng([c.seed, 104729, block])
            self.encoders[block] = block_rng.standard_normal((channels, CODE_DIM)) / math.sqrt(CODE_DIM)
            self.markers[block] = 1.5 * block_rng.standard_normal(channels) / math.sqrt(channels) * math.sqrt(CODE_DIM)
            self.carriers[block] = block_rng.standard_normal(channels) / math.sqrt(channels) * math.sqrt(CODE_DIM)
        self.cells = _cell_centres(c.feature_grid_hw).reshape(-1, 2)
        self.geometry_cells = _cell_centres(c.geometry_grid_hw)
        self.tau = np.linspace(0.0, 1.0, c.video_slots)
        self.time_offsets_s = np.linspace(0.0, c.horizon_s, c.video_slots)
        del rng

    # -- scenes ---------------------------------------------------------------------------

    def scene(self, scene_index: int) -> Scene:
        c = self.config
        rng = np.random.default_rng([c.seed, 1, scene_index])
        environment = "indoor" if scene_index % 2 == 0 else "outdoor"
        low, high = SCALE_RANGE_M[environment]
        depth_ahead = math.exp(rng.uniform(math.log(low), math.log(high)))
        tilt = rng.uniform(-0.4, 0.4)  # plane normal tilted about x
        normal = np.array([0.0, math.sin(tilt), -math.cos(tilt)])  # facing the camera
        rays = np.concatenate((self.geometry_cells, np.ones(self.geometry_cells.shape[:2] + (1,))), -1)
        # Plane through (0, 0, depth_ahead) with that normal: t = (n . X0) / (n . ray).
        along = (normal @ np.array([0.0, 0.0, depth_ahead])) / (rays @ normal)
        points = along[..., None] * rays
        geometry = np.zeros(c.geometry_grid_hw + (GEOMETRY_CHANNELS,))
        geometry[..., 0:3] = _signed_log(points)
        geometry[..., 3:6] = normal
        geometry[..., 6] = np.log(points[..., 2])
        geometry[..., 7] = 1.0
        if geometry[..., 7].size > 2 and rng.random() < 0.5:  # one invalid cell (sky, glare)
            i, j = rng.integers(c.geometry_grid_hw[0]), rng.integers(c.geometry_grid_hw[1])
            geometry[i, j, :7] = 0.0
            geometry[i, j, 7] = 0.0
        valid = geometry[..., 7] > 0.5
        scale = float(np.clip(np.median(points[..., 2][valid]), 0.1, 100.0))
        h, w = c.feature_grid_hw
        background = c.background_std * rng.standard_normal((len(c.dit_blocks), h, w, c.backbone_channels))
        return Scene(f"scene-{scene_index:05d}", environment, scale, geometry, background)

    # -- records --------------------------------------------------------------------------

    def _texture(self, scene_index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scene's texture: wave vectors (3, 2), phases (3,), amplitudes (3,)."""
        rng = np.random.default_rng([self.config.seed, 3, scene_index])
        return rng.normal(0.0, 4.0, (3, 2)), rng.uniform(0, 2 * math.pi, 3), rng.uniform(0.5, 1.0, 3)

    def _envelope(self, texture: tuple[np.ndarray, np.ndarray, np.ndarray], shift: np.ndarray) -> np.ndarray:
        """(T, 2) image shifts -> (T, N) motion-signal strength in [0.3, 1] of each cell."""
        waves, phases, amplitudes = texture
        points = self.cells[None, :, :] + shift[:, None, :]
        field = (amplitudes * np.sin(points @ waves.T + phases)).sum(-1) / amplitudes.sum()
        return 0.3 + 0.7 / (1.0 + np.exp(-3.0 * field))

    def _occupancy(self, path: np.ndarray, width: float) -> np.ndarray:
        """(T, 2) image positions of an object -> (T, N) fraction of each cell it covers, in [0, 1]."""
        distance2 = ((self.cells[None, :, :] - path[:, None, :]) ** 2).sum(-1)
        return np.clip(1.6 * np.exp(-0.5 * distance2 / max(width, 1e-6) ** 2) - 0.3, 0.0, 1.0)

    @staticmethod
    def code(positions: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """(T, 5) ``(p / s0, sin psi, cos psi - 1)``."""
        return np.concatenate((positions, np.sin(yaw)[:, None], (np.cos(yaw) - 1.0)[:, None]), -1)

    @staticmethod
    def image_shift(positions: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """(T, 2) apparent shift of the scene plane in the image (normalised units): a turn to the
        right or a move to the right moves the scene left; a move down moves it up."""
        return np.stack((-(np.tan(yaw) + positions[:, 0]), -positions[:, 1]), -1)

    def record(self, scene: Scene, scene_index: int, record_index: int, task: str | None = None) -> PoseRecord:
        c = self.config
        rng = np.random.default_rng([c.seed, 2, scene_index, record_index])
        if task is None:
            family = FAMILIES[rng.choice(len(FAMILIES), p=FAMILY_WEIGHTS)]
            task = TASKS[family][rng.integers(len(TASKS[family]))]
        else:
            family = next((f for f, tasks in TASKS.items() if task in tasks), None)
            if family is None:
                raise InvalidArgumentError(f"unknown task {task!r}")
        trajectory = make_trajectory(task, self.tau, rng)
        code = self.code(trajectory.positions, trajectory.yaw_rad)  # (T, 5)
        envelope = self._envelope(self._texture(scene_index), self.image_shift(trajectory.positions, trajectory.yaw_rad))

        # Independently moving objects: they occlude the scene and carry their own motion.
        visible = np.ones_like(envelope)
        objects = []
        for _ in range(c.distractors):
            other = make_trajectory(str(rng.choice(ALL_TASKS)), self.tau, rng)
            start = rng.uniform(-1, 1, 2) * np.array(IMAGE_HALF_EXTENT)
            velocity = rng.uniform(-1, 1, 2) * np.array(IMAGE_HALF_EXTENT)
            occupancy = self._occupancy(start[None, :] + self.tau[:, None] * velocity[None, :], c.object_width)
            visible = visible * (1.0 - occupancy)
            objects.append((occupancy, self.code(other.positions, other.yaw_rad)))

        h, w = c.feature_grid_hw
        n_cells, channels = h * w, c.backbone_channels
        n_states, n_taps = len(c.schedule_indices), len(c.dit_blocks)
        features = np.empty((n_states, n_taps, c.video_slots, n_cells, channels))
        anchor = np.empty((n_states, n_taps, 1, n_cells, channels))
        for l, block in enumerate(c.dit_blocks):
            encoder, marker = self.encoders[block], self.markers[block]
            carrier = self.carriers[block]
            signal = (visible * envelope)[:, :, None] * (carrier[None, None, :] + (code @ encoder.T)[:, None, :])
            seen_objects = np.zeros((1, n_cells, channels))
            for occupancy, object_code in objects:
                signal = signal + occupancy[:, :, None] * (marker[None, None, :] + (object_code @ encoder.T)[:, None, :])
                seen_objects = seen_objects + occupancy[:1, :, None] * marker[None, None, :]
            background = scene.background[l].reshape(n_cells, channels)
            clean = tap_gain(block) * signal + background[None]
            first = background[None] + tap_gain(block) * seen_objects
            for s, k in enumerate(c.schedule_indices):
                noise_std = c.noise_std * (1.0 - k / SCHEDULE_LENGTH)
                features[s, l] = clean + noise_std * rng.standard_normal(clean.shape)
                anchor[s, l] = first
        noise_levels = np.array([[1.0 - k / SCHEDULE_LENGTH] * c.video_slots for k in c.schedule_indices])

        rotations = yaw_matrices(trajectory.yaw_rad)
        rotations[0] = np.eye(3)
        positions_m = scene.scale_m * trajectory.positions
        positions_m[0] = 0.0
        metadata = RecordMetadata(
            record_id=f"{scene.scene_id}/{record_index:04d}", scene_id=scene.scene_id, family=family, task=task,
            environment=scene.environment, instruction=trajectory.instruction)  # type: ignore[arg-type]
        return PoseRecord(
            features=features.reshape(n_states, n_taps, c.video_slots, h, w, channels).astype(np.float32),
            anchor=anchor.reshape(n_states, n_taps, 1, h, w, channels).astype(np.float32),
            noise_levels=noise_levels.astype(np.float32),
            geometry=scene.geometry.astype(np.float32),
            teacher_rotations=rotations,
            teacher_positions_m=positions_m,
            time_offsets_s=self.time_offsets_s.copy(),
            metadata=metadata,
            schedule_indices=c.schedule_indices,
            dit_blocks=c.dit_blocks,
        )

    def records(self, scenes: int, records_per_scene: int, first_scene: int = 0) -> Iterator[PoseRecord]:
        if scenes < 1 or records_per_scene < 1:
            raise InvalidArgumentError(f"scenes and records_per_scene must be >= 1, got {scenes}, {records_per_scene}")
        for scene_index in range(first_scene, first_scene + scenes):
            scene = self.scene(scene_index)
            for record_index in range(records_per_scene):
                yield self.record(scene, scene_index, record_index)
