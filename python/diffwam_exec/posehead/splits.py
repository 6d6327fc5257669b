"""Scene-level splits of a record store (train / validation / test by a hash of the scene id, so
that no scene is on both sides), their manifest beside the shards, nested training subsets, and
the split a checkpoint was trained on."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffwam_exec.errors import EmptyError, InvalidArgumentError, OutOfRangeError
from diffwam_exec.posehead.records import RecordStore


# --------------------------------------------------------------------------------------------
# Splits and subsets


def scene_fraction(scene_id: str, salt: str = "diffwam-split") -> float:
    """A deterministic number in [0, 1) from the scene id alone (SHA-256), for splitting."""
    import hashlib

    digest = hashlib.sha256(f"{salt}\0{scene_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64


PARTITIONS = ("train", "validation", "test")
SPLIT_MANIFEST = "split.json"
SPLIT_FORMAT = "diffwam-posehead-split"
DEFAULT_SALT = "diffwam-split"


@dataclass(frozen=True)
class SplitSpec:
    """How scenes are split three ways: a scene whose ``scene_fraction`` is below
    ``test_fraction`` is a test scene, below ``test_fraction + validation_fraction`` a
    validation scene, else a training scene. A pure function of the scene id, so adding records
    never moves a scene; training selects models on validation only, and the test scenes are
    seen by ``evaluate`` alone."""

    validation_fraction: float = 0.1
    test_fraction: float = 0.2
    salt: str = DEFAULT_SALT

    def __post_init__(self) -> None:
        for name in ("validation_fraction", "test_fraction"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 < value < 1.0):
                raise InvalidArgumentError(f"{name} must be in (0, 1), got {value!r}")
        if self.validation_fraction + self.test_fraction >= 1.0:
            raise InvalidArgumentError(f"validation_fraction + test_fraction must be < 1 (training scenes are the "
                                       f"rest), got {self.validation_fraction} + {self.test_fraction}")

    def partition(self, scene_id: str) -> str:
        fraction = scene_fraction(scene_id, self.salt)
        if fraction < self.test_fraction:
            return "test"
        return "validation" if fraction < self.test_fraction + self.validation_fraction else "train"

    def as_json(self) -> dict:
        return {"validation_fraction": self.validation_fraction, "test_fraction": self.test_fraction, "salt": self.salt}

    @classmethod
    def from_json(cls, values: dict) -> "SplitSpec":
        try:
            return cls(float(values["validation_fraction"]), float(values["test_fraction"]), str(values["salt"]))
        except (KeyError, TypeError, ValueError) as error:
            raise InvalidArgumentError(f"not a split specification: {values!r} ({error})") from None


def scene_split(store: RecordStore, spec: SplitSpec = SplitSpec()) -> dict[str, list[int]]:
    """{"train", "validation", "test": record indices}: every record of a scene lands in the same
    partition, chosen by the scene id alone (paper sec:exp_setup: partitions separated at the
    scene level). Each partition must have records."""
    split: dict[str, list[int]] = {name: [] for name in PARTITIONS}
    for index, entry in enumerate(store.entries):
        split[spec.partition(entry.metadata.scene_id)].append(index)
    for side, indices in split.items():
        if not indices:
            raise EmptyError(f"scene split: no {side} records (scenes: {len({e.metadata.scene_id for e in store.entries})}, "
                             f"validation fraction {spec.validation_fraction}, test fraction {spec.test_fraction})")
    return split


def scenes_by_partition(store: RecordStore, split: dict[str, list[int]]) -> dict[str, list[str]]:
    return {side: sorted({store.entries[i].metadata.scene_id for i in indices}) for side, indices in split.items()}


def manifest_path(store: RecordStore) -> Path:
    """Where a store's split manifest lives: beside its (first) shard."""
    return store.paths[0].parent / SPLIT_MANIFEST


def write_split_manifest(store: RecordStore, spec: SplitSpec = SplitSpec()) -> Path:
    """Write ``split.json`` beside the shards: the specification and, for reading, each
    partition's scene ids. A manifest already there with another specification is refused."""
    path = manifest_path(store)
    existing = read_split_manifest(store)
    if existing is not None and existing != spec:
        raise InvalidArgumentError(f"{path}: the records are already split as {existing.as_json()}, not {spec.as_json()}")
    payload = {"format": SPLIT_FORMAT, "version": 1, **spec.as_json(), "scenes": scenes_by_partition(store, scene_split(store, spec))}
    temporary = path.with_name(path.name + ".tmp")
    temporary.write_text(json.dumps(payload, indent=1))
    os.replace(temporary, path)
    return path


def read_split_manifest(store: RecordStore) -> SplitSpec | None:
    path = manifest_path(store)
    if not path.is_file():
        return None
    try:
        payload = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise InvalidArgumentError(f"{path}: not a readable split manifest ({error})") from error
    if not isinstance(payload, dict) or payload.get("format") != SPLIT_FORMAT:
        raise InvalidArgumentError(f"{path}: not a {SPLIT_FORMAT} file")
    return SplitSpec.from_json(payload)


def split_spec_for(store: RecordStore, validation_fraction: float | None = None, test_fraction: float | None = None) -> SplitSpec:
    """The store's own split (its manifest) or, without one, the fractions given (defaults
    0.1 / 0.2). Fractions that contradict the manifest are refused: one set of records has one
    test set."""
    manifest = read_split_manifest(store)
    if manifest is None:
        default = SplitSpec()
        return SplitSpec(default.validation_fraction if validation_fraction is None else validation_fraction,
                         default.test_fraction if test_fraction is None else test_fraction)
    for name, value in (("validation_fraction", validation_fraction), ("test_fraction", test_fraction)):
        if value is not None and value != getattr(manifest, name):
            raise InvalidArgumentError(f"{manifest_path(store)}: the records' split has {name} "
                                       f"{getattr(manifest, name)}, not {value}")
    return manifest


def nested_subset(indices: Sequence[int], size: int | None, seed: int = 0) -> list[int]:
    """The first ``size`` of a fixed seeded permutation of ``indices`` (all when None): subsets of
    growing size are nested, as the paper's 1k/4k/16k/64k training sets (tab:scaling)."""
    order = [indices[i] for i in np.random.default_rng(seed).permutation(len(indices))]
    if size is None:
        return order
    if size < 1 or size > len(order):
        raise OutOfRangeError(f"training-set size {size} not in [1, {len(order)}]")
    return order[:size]


@dataclass(frozen=True)
class Split:
    """Where a store's records go: ``train`` (optionally a nested subset), ``validation`` (model
    selection) and ``test`` (``evaluate`` only), by ``spec``; ``scenes``: each partition's scene ids."""

    train: list[int] = field(default_factory=list)
    validation: list[int] = field(default_factory=list)
    test: list[int] = field(default_factory=list)
    spec: SplitSpec = field(default_factory=SplitSpec)
    scenes: dict[str, list[str]] = field(default_factory=dict)

    def record(self) -> dict:
        """What a checkpoint stores: the specification and every partition's scene ids."""
        return {**self.spec.as_json(), "scenes": self.scenes}


def make_split(store: RecordStore, spec: SplitSpec = SplitSpec(), train_records: int | None = None,
               seed: int = 0) -> Split:
    if not isinstance(spec, SplitSpec):
        raise InvalidArgumentError(f"spec must be a SplitSpec, got {type(spec).__name__}")
    split = scene_split(store, spec)
    return Split(train=nested_subset(split["train"], train_records, seed), validation=split["validation"],
                 test=split["test"], spec=spec, scenes=scenes_by_partition(store, split))


def split_from_checkpoint(store: RecordStore, payload: dict, source: str = "checkpoint") -> Split:
    """The split a checkpoint was trained with, applied to ``store``. Refused if the checkpoint
    has none, or if a validation or test scene here is one the checkpoint trained on."""
    record = payload.get("split")
    if not isinstance(record, dict):
        raise InvalidArgumentError(f"{source}: records no split (written before the three-way split): "
                                   "it cannot say which scenes it never saw; evaluate it with --split all, or retrain")
    split = make_split(store, SplitSpec.from_json(record))
    trained_on = set(record.get("scenes", {}).get("train", []))
    for side in ("test", "validation"):
        overlap = sorted(set(split.scenes[side]) & trained_on)
        if overlap:
            raise InvalidArgumentError(f"{source}: {len(overlap)} of the {side} scenes here were among its training "
                                       f"scenes ({overlap[:5]}...): refused")
    return split
