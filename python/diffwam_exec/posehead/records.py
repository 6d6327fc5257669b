"""Distillation records (paper eq:opd_paired_record) and their shards.

A record pairs what the head reads with what it is trained against, from one rollout:

* ``features``     (S, L, T_v, H_z, W_z, C)  predictive hidden states Z at the stored schedule
                                             indices and DiT taps (``schedule_indices``, ``dit_blocks``)
* ``anchor``       (S, L, 1, H_z, W_z, C)    observation-anchor states A_0
* ``noise_levels`` (S, T_v) in [0, 1]        each slot's native timestep / schedule maximum
* ``geometry``     (H_g, W_g, 8)             first-frame grid G_0 (layout: ``geometry.py``)
* ``teacher_rotations`` (39, 3, 3), ``teacher_positions_m`` (39, 3): tau* = ``Cn_T_Ck`` in the
  capture camera frame RDF (x right, y down, z forward), metres, the identity first
* ``time_offsets_s`` (39,): delta_k, seconds from the capture time, delta_0 = 0
* metadata: record id, scene id (the split key), task family and type, indoor/outdoor, instruction.

A record may store more taps / states than a head reads: ``select`` picks a head's subset by DiT
block number and schedule index, so the paper's layer and evaluation-count ablations are a matter
of configuration over one set of records.

Shards are safetensors files (``shard-NNNNN.safetensors``): each array stacked over the shard's
records (features and anchor in the writer's ``feature_dtype``, float32 otherwise), and the
safetensors metadata header holding the format name and version, the stored schedule indices and
taps, and the records' metadata as JSON. Reading is lazy (memory-mapped, one row at a time), so a
store can be larger than memory. All records of a store share one layout."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from diffwam_exec.errors import EmptyError, InvalidArgumentError, InvalidSizeError, OutOfRangeError
from diffwam_exec.posehead.config import GEOMETRY_CHANNELS
from diffwam_exec.so3_numpy import check_rotations
from diffwam_exec.posehead.validation import check_finite, check_shape


FORMAT_NAME = "diffwam-posehead-records"
FORMAT_VERSION = 1
SHARD_PATTERN = "shard-{:05d}.safetensors"
ENVIRONMENTS = ("indoor", "outdoor")
FEATURE_DTYPES = {"float32": torch.float32, "float16": torch.float16, "bfloat16": torch.bfloat16}
ARRAYS = ("features", "anchor", "noise_levels", "geometry", "teacher_rotations", "teacher_positions_m", "time_offsets_s")

Environment = Literal["indoor", "outdoor"]


class RecordFormatError(InvalidArgumentError):
    """A file that is not a record shard of this format/version, or shards that disagree."""


@dataclass(frozen=True)
class RecordMetadata:
    record_id: str
    scene_id: str
    """Records of one scene go to the same split (``scene_split``)."""
    family: str
    """Task family (the paper's: basic_motion, object_interaction, spatial_navigation, scene_understanding)."""
    task: str
    environment: Environment
    instruction: str

    def __post_init__(self) -> None:
        for name in ("record_id", "scene_id", "family", "task"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise InvalidArgumentError(f"RecordMetadata.{name} must be a non-empty string, got {value!r}")
        if self.environment not in ENVIRONMENTS:
            raise InvalidArgumentError(f"RecordMetadata.environment must be one of {ENVIRONMENTS}, got {self.environment!r}")
        if not isinstance(self.instruction, str):
            raise InvalidArgumentError(f"RecordMetadata.instruction must be a string, got {type(self.instruction).__name__}")


@dataclass(frozen=True, eq=False)
class PoseRecord:
    """One distillation record; arrays without a batch axis (shapes in the module docstring)."""

    features: np.ndarray
    anchor: np.ndarray
    noise_levels: np.ndarray
    geometry: np.ndarray
    teacher_rotations: np.ndarray
    teacher_positions_m: np.ndarray
    time_offsets_s: np.ndarray
    metadata: RecordMetadata
    schedule_indices: tuple[int, ...]
    dit_blocks: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "schedule_indices", tuple(int(k) for k in self.schedule_indices))
        object.__setattr__(self, "dit_blocks", tuple(int(b) for b in self.dit_blocks))
        self.validate()

    @property
    def layout(self) -> "RecordLayout":
        s, l, t, h, w, c = self.features.shape
        return RecordLayout(self.schedule_indices, self.dit_blocks, t, (h, w), c, tuple(self.geometry.shape[:2]),
                            self.teacher_positions_m.shape[0])

    def validate(self) -> None:
        """InvalidSizeError / NonFiniteError / OutOfRangeError / NotRotationError on a bad record."""
        if not isinstance(self.metadata, RecordMetadata):
            raise InvalidArgumentError(f"metadata must be a RecordMetadata, got {type(self.metadata).__name__}")
        s, l = len(self.schedule_indices), len(self.dit_blocks)
        if s == 0 or l == 0 or len(set(self.schedule_indices)) != s or len(set(self.dit_blocks)) != l:
            raise InvalidArgumentError(
                f"schedule_indices {self.schedule_indices} and dit_blocks {self.dit_blocks} must be non-empty and distinct")
        check_shape("features", self.features, (s, l, None, None, None, None), ("S", "L", "T_v", "H_z", "W_z", "C"))
        _, _, t, h, w, c = self.features.shape
        check_shape("anchor", self.anchor, (s, l, 1, h, w, c), ("S", "L", "1", "H_z", "W_z", "C"))
        check_shape("noise_levels", self.noise_levels, (s, t), ("S", "T_v"))
        check_shape("geometry", self.geometry, (None, None, GEOMETRY_CHANNELS), ("H_g", "W_g", "8"))
        check_shape("teacher_positions_m", self.teacher_positions_m, (t, 3), ("T_v", "3"))
        check_shape("teacher_rotations", self.teacher_rotations, (t, 3, 3), ("T_v", "3", "3"))
        check_shape("time_offsets_s", self.time_offsets_s, (t,), ("T_v",))
        for name in ARRAYS:
            check_finite(name, np.asarray(getattr(self, name), dtype=np.float64))
        levels = np.asarray(self.noise_levels)
        if levels.min() < 0 or levels.max() > 1:
            raise OutOfRangeError("noise_levels: expected values in [0, 1] (timestep / schedule maximum)")
        check_rotations("teacher_rotations", np.asarray(self.teacher_rotations, dtype=np.float64), 1e-4)
        delta = np.asarray(self.time_offsets_s, dtype=np.float64)
        if delta[0] != 0.0 or np.any(np.diff(delta) <= 0):
            raise OutOfRangeError("time_offsets_s: expected 0 = delta_0 < delta_1 < ...")
        if np.abs(np.asarray(self.teacher_positions_m[0])).max() > 1e-6 or \
                np.abs(np.asarray(self.teacher_rotations[0], dtype=np.float64) - np.eye(3)).max() > 1e-6:
            raise InvalidArgumentError("the teacher trajectory must start at the identity pose (Cn_T_C0 = I)")


@dataclass(frozen=True)
class RecordLayout:
    """What every record of a store shares."""

    schedule_indices: tuple[int, ...]
    dit_blocks: tuple[int, ...]
    video_slots: int
    feature_grid_hw: tuple[int, int]
    backbone_channels: int
    geometry_grid_hw: tuple[int, int]
    n_poses: int

    def selection(self, schedule_indices: Sequence[int], dit_blocks: Sequence[int]) -> tuple[list[int], list[int]]:
        """Positions of the wanted states and taps in the stored axes; InvalidArgumentError if absent."""
        missing_states = [k for k in schedule_indices if k not in self.schedule_indices]
        missing_taps = [b for b in dit_blocks if b not in self.dit_blocks]
        if missing_states or missing_taps:
            raise InvalidArgumentError(
                f"the records store schedule indices {self.schedule_indices} and DiT blocks {self.dit_blocks}; "
                f"missing schedule indices {missing_states} / DiT blocks {missing_taps}")
        return ([self.schedule_indices.index(k) for k in schedule_indices],
                [self.dit_blocks.index(b) for b in dit_blocks])


def _layout_to_json(layout: RecordLayout) -> str:
    return json.dumps(asdict(layout))


def _layout_from_json(text: str) -> RecordLayout:
    raw = json.loads(text)
    return RecordLayout(tuple(raw["schedule_indices"]), tuple(raw["dit_blocks"]), int(raw["video_slots"]),
                        tuple(raw["feature_grid_hw"]), int(raw["backbone_channels"]),
                        tuple(raw["geometry_grid_hw"]), int(raw["n_poses"]))


# --------------------------------------------------------------------------------------------
# Writing


class ShardWriter:
    """Writes records into ``directory`` as shards of ``records_per_shard`` (the last may be
    shorter). Use as a context manager, or call ``close()``: the buffered records are flushed then.
    Refuses a directory that already holds shards, so two stores never mix by accident."""

    def __init__(self, directory: str | os.PathLike, records_per_shard: int = 256, feature_dtype: str = "float32") -> None:
        if records_per_shard < 1:
            raise InvalidArgumentError(f"records_per_shard must be >= 1, got {records_per_shard}")
        if feature_dtype not in FEATURE_DTYPES:
            raise InvalidArgumentError(f"feature_dtype must be one of {sorted(FEATURE_DTYPES)}, got {feature_dtype!r}")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if any(self.directory.glob("shard-*.safetensors")):
            raise InvalidArgumentError(f"{self.directory} already holds record shards")
        self.records_per_shard = records_per_shard
        self.feature_dtype = FEATURE_DTYPES[feature_dtype]
        self._buffer: list[PoseRecord] = []
        self._layout: RecordLayout | None = None
        self._ids: set[str] = set()
        self.paths: list[Path] = []
        self.count = 0

    def add(self, record: PoseRecord) -> None:
        if not isinstance(record, PoseRecord):
            raise InvalidArgumentError(f"expected a PoseRecord, got {type(record).__name__}")
        if self._layout is None:
            self._layout = record.layout
        elif record.layout != self._layout:
            raise InvalidSizeError(f"record {record.metadata.record_id}: layout {record.layout} differs from {self._layout}")
        if record.metadata.record_id in self._ids:
            raise InvalidArgumentError(f"duplicate record id {record.metadata.record_id!r}")
        self._ids.add(record.metadata.record_id)
        self._buffer.append(record)
        self.count += 1
        if len(self._buffer) == self.records_per_shard:
            self._flush()

    def extend(self, records: Iterable[PoseRecord]) -> None:
        for record in records:
            self.add(record)

    def _flush(self) -> None:
        if not self._buffer:
            return
        from safetensors.torch import save_file

        def stacked(name: str, dtype: torch.dtype) -> torch.Tensor:
            return torch.from_numpy(np.stack([np.asarray(getattr(r, name), dtype=np.float32) for r in self._buffer])).to(dtype)

        tensors = {name: stacked(name, self.feature_dtype if name in ("features", "anchor") else torch.float32)
                   for name in ARRAYS}
        metadata = {
            "format": FORMAT_NAME,
            "version": str(FORMAT_VERSION),
            "layout": _layout_to_json(self._layout),  # type: ignore[arg-type]
            "records": json.dumps([asdict(r.metadata) for r in self._buffer]),
        }
        path = self.directory / SHARD_PATTERN.format(len(self.paths))
        save_file(tensors, str(path), metadata=metadata)
        self.paths.append(path)
        self._buffer = []

    def close(self) -> list[Path]:
        self._flush()
        return self.paths

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if exc_type is None:
            self.close()


def write_shards(directory: str | os.PathLike, records: Iterable[PoseRecord], records_per_shard: int = 256,
                 feature_dtype: str = "float32") -> list[Path]:
    with ShardWriter(directory, records_per_shard, feature_dtype) as writer:
        writer.extend(records)
    if writer.count == 0:
        raise EmptyError("write_shards: no records")
    return writer.paths


# --------------------------------------------------------------------------------------------
# Reading


def shard_paths(source: str | os.PathLike | Sequence[str | os.PathLike]) -> list[Path]:
    """A directory (its ``shard-*.safetensors`` in name order), one shard, or a list of shards."""
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if path.is_dir():
            paths = sorted(path.glob("shard-*.safetensors"))
            if not paths:
                raise EmptyError(f"{path}: no record shards (shard-*.safetensors)")
            return paths
        sources: Sequence[str | os.PathLike] = [path]
    else:
        sources = source
    paths = [Path(p) for p in sources]
    if not paths:
        raise EmptyError("no record shards given")
    for path in paths:
        if not path.is_file():
            raise InvalidArgumentError(f"{path}: no such record shard")
    return paths


@dataclass(frozen=True)
class _Entry:
    shard: int
    row: int
    metadata: RecordMetadata


class RecordStore:
    """Random access to the records of a set of shards, reading one row at a time.

    Opening reads only the shards' headers. ``record(i)`` returns a ``PoseRecord`` (numpy, float32);
    ``tensors(i, schedule_indices, dit_blocks)`` the torch tensors a head reads, restricted to the
    chosen states and taps. Safe to use from DataLoader workers (each process opens its own
    memory maps on first use).
    """

    def __init__(self, source: str | os.PathLike | Sequence[str | os.PathLike]) -> None:
        from safetensors import safe_open

        self.paths = shard_paths(source)
        self.entries: list[_Entry] = []
        layout: RecordLayout | None = None
        for index, path in enumerate(self.paths):
            try:
                with safe_open(str(path), framework="pt") as handle:
                    header = handle.metadata() or {}
                    keys = set(handle.keys())
                    rows = handle.get_slice("features").get_shape()[0] if "features" in keys else -1
            except Exception as error:  # safetensors raises its own error types for a damaged header
                raise RecordFormatError(f"{path}: not a readable safetensors shard ({error})") from error
            if header.get("format") != FORMAT_NAME:
                raise RecordFormatError(f"{path}: not a {FORMAT_NAME} shard")
            if header.get("version") != str(FORMAT_VERSION):
                raise RecordFormatError(f"{path}: format version {header.get('version')}, this reader reads {FORMAT_VERSION}")
            missing = sorted(set(ARRAYS) - keys)
            if missing:
                raise RecordFormatError(f"{path}: lacks arrays {missing}")
            shard_layout = _layout_from_json(header["layout"])
            if layout is None:
                layout = shard_layout
            elif shard_layout != layout:
                raise RecordFormatError(f"{path}: layout {shard_layout} differs from the first shard's {layout}")
            metadata = [RecordMetadata(**m) for m in json.loads(header["records"])]
            if len(metadata) != rows:
                raise RecordFormatError(f"{path}: {rows} rows but {len(metadata)} metadata entries")
            self.entries.extend(_Entry(index, row, m) for row, m in enumerate(metadata))
        assert layout is not None
        self.layout = layout
        ids = [e.metadata.record_id for e in self.entries]
        if len(set(ids)) != len(ids):
            raise RecordFormatError("record ids are not unique across the shards")
        self._handles: dict[int, object] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.entries)

    def metadata(self, index: int) -> RecordMetadata:
        return self.entries[self._check(index)].metadata

    def index_of(self, record_id: str) -> int:
        if not hasattr(self, "_by_id"):
            self._by_id = {e.metadata.record_id: i for i, e in enumerate(self.entries)}
        try:
            return self._by_id[record_id]
        except KeyError:
            raise InvalidArgumentError(f"no record with id {record_id!r} in {len(self)} records") from None

    def _check(self, index: int) -> int:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < len(self.entries):
            raise OutOfRangeError(f"record index {index!r} out of range [0, {len(self.entries)})")
        return int(index)

    def _handle(self, shard: int):
        from safetensors import safe_open

        if os.getpid() != self._pid:  # forked into a worker: do not share the parent's maps
            self._handles, self._pid = {}, os.getpid()
        handle = self._handles.get(shard)
        if handle is None:
            handle = safe_open(str(self.paths[shard]), framework="pt")
            self._handles[shard] = handle
        return handle

    def _row(self, index: int, name: str) -> torch.Tensor:
        entry = self.entries[self._check(index)]
        return self._handle(entry.shard).get_slice(name)[entry.row]

    def tensors(self, index: int, schedule_indices: Sequence[int] | None = None,
                dit_blocks: Sequence[int] | None = None) -> dict[str, torch.Tensor]:
        """{array name: float32 tensor} for one record, features/anchor/noise levels restricted to
        the given schedule indices and DiT blocks (default: all stored), in the order given."""
        states, taps = self.layout.selection(
            self.layout.schedule_indices if schedule_indices is None else schedule_indices,
            self.layout.dit_blocks if dit_blocks is None else dit_blocks)
        out = {name: self._row(index, name).to(torch.float32) for name in ARRAYS}
        state_index, tap_index = torch.tensor(states), torch.tensor(taps)
        for name in ("features", "anchor"):
            out[name] = out[name].index_select(0, state_index).index_select(1, tap_index)
        out["noise_levels"] = out["noise_levels"].index_select(0, state_index)
        return out

    def record(self, index: int) -> PoseRecord:
        arrays = {name: value.numpy() for name, value in self.tensors(index).items()}
        return PoseRecord(metadata=self.metadata(index), schedule_indices=self.layout.schedule_indices,
                          dit_blocks=self.layout.dit_blocks, **arrays)

    def __iter__(self) -> Iterator[PoseRecord]:
        for index in range(len(self)):
            yield self.record(index)

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_handles"] = {}
        return state
