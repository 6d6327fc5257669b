"""Streaming batches of records for training and evaluation.

``RecordBatches`` is a ``torch.utils.data.IterableDataset`` that yields ready batches (use it with
``DataLoader(dataset, batch_size=None)``). Records are read lazily from the shards, so the data
set never has to fit in memory.

Order (what makes resuming and data parallelism exact): the stream is a sequence of global
batches. Epoch e visits the chosen records in the permutation drawn from ``seed + e`` (or in the
given order, ``shuffle=False``); global batch i holds positions ``i G .. (i + 1) G - 1`` of the
concatenated epochs, G = ``batch_size * world_size``, and rank r takes every ``world_size``-th of
them starting at r. DataLoader workers take whole batches in turn (worker w: batches w, w + W,
...), which the DataLoader returns in order, so the batch sequence is the same with or without
workers. ``start_batch`` skips that many global batches: a run resumed at step n sees exactly the
batches a run that never stopped would have seen from step n on.

A training stream (``epochs=None``) is infinite; an evaluation stream (``shuffle=False,
epochs=1``) visits every record once, its last batch possibly short (``drop_last=False``).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from diffwam_exec.errors import EmptyError, InvalidArgumentError, InvalidSizeError
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.inputs import PoseHeadInputs
from diffwam_exec.posehead.records import RecordMetadata, RecordStore


@dataclass(frozen=True, eq=False)
class Batch:
    """Inputs of the head, the teacher trajectory and the records' metadata, batch first."""

    inputs: PoseHeadInputs
    teacher_rotations: torch.Tensor
    """(B, 39, 3, 3) ``Cn_R_Ck``."""
    teacher_positions_m: torch.Tensor
    """(B, 39, 3) metres, capture camera frame RDF."""
    metadata: tuple[RecordMetadata, ...]
    indices: tuple[int, ...]
    """The records' indices in the store."""

    def to(self, device: torch.device | str) -> "Batch":
        inputs = PoseHeadInputs(*(getattr(self.inputs, n).to(device) for n in ("features", "anchor", "noise_levels", "geometry")))
        return Batch(inputs, self.teacher_rotations.to(device), self.teacher_positions_m.to(device), self.metadata, self.indices)

    def __len__(self) -> int:
        return len(self.indices)


def check_layout(store: RecordStore, config: PoseHeadConfig) -> None:
    """InvalidSizeError / InvalidArgumentError unless a head of ``config`` can read ``store``."""
    layout = store.layout
    layout.selection(config.schedule_indices, config.dit_blocks)
    expected = {"video_slots": config.video_slots, "feature_grid_hw": tuple(config.feature_grid_hw),
                "backbone_channels": config.backbone_channels, "geometry_grid_hw": tuple(config.geometry_grid_hw),
                "n_poses": config.n_poses}
    for name, value in expected.items():
        if tuple(np.atleast_1d(getattr(layout, name))) != tuple(np.atleast_1d(value)):
            raise InvalidSizeError(f"records have {name} = {getattr(layout, name)}, the head expects {value}")


def collate(store: RecordStore, indices: Sequence[int], config: PoseHeadConfig) -> Batch:
    rows = [store.tensors(i, config.schedule_indices, config.dit_blocks) for i in indices]

    def stack(name: str) -> torch.Tensor:
        return torch.stack([row[name] for row in rows])

    inputs = PoseHeadInputs(stack("features"), stack("anchor"), stack("noise_levels"), stack("geometry"))
    return Batch(inputs, stack("teacher_rotations"), stack("teacher_positions_m"),
                 tuple(store.metadata(i) for i in indices), tuple(int(i) for i in indices))


class RecordBatches(IterableDataset):
    """Batches of ``indices`` of ``store`` for a head of ``config`` (order: module docstring)."""

    def __init__(
        self,
        store: RecordStore,
        indices: Sequence[int],
        config: PoseHeadConfig,
        batch_size: int,
        *,
        shuffle: bool = True,
        seed: int = 0,
        epochs: int | None = None,
        start_batch: int = 0,
        rank: int = 0,
        world_size: int = 1,
        drop_last: bool = True,
    ) -> None:
        super().__init__()
        if len(indices) == 0:
            raise EmptyError("RecordBatches: no records")
        if batch_size < 1 or world_size < 1 or not 0 <= rank < world_size:
            raise InvalidArgumentError(f"need batch_size >= 1 and 0 <= rank < world_size, got {batch_size}, {rank}, {world_size}")
        if epochs is not None and epochs < 1:
            raise InvalidArgumentError(f"epochs must be >= 1 or None, got {epochs}")
        if start_batch < 0:
            raise InvalidArgumentError(f"start_batch must be >= 0, got {start_batch}")
        if drop_last and len(indices) < batch_size * world_size:
            raise EmptyError(f"{len(indices)} records cannot fill one global batch of {batch_size} x {world_size}")
        check_layout(store, config)
        self.store, self.indices, self.config = store, list(indices), config
        self.batch_size, self.shuffle, self.seed, self.epochs = batch_size, shuffle, seed, epochs
        self.start_batch, self.rank, self.world_size, self.drop_last = start_batch, rank, world_size, drop_last

    def epoch_order(self, epoch: int) -> list[int]:
        if not self.shuffle:
            return list(self.indices)
        permutation = np.random.default_rng([self.seed, epoch]).permutation(len(self.indices))
        return [self.indices[i] for i in permutation]

    def _positions(self) -> Iterator[int]:
        epochs = itertools.count() if self.epochs is None else range(self.epochs)
        for epoch in epochs:
            yield from self.epoch_order(epoch)

    def global_batches(self) -> Iterator[list[int]]:
        """Record indices of each global batch, from ``start_batch`` on."""
        size = self.batch_size * self.world_size
        stream = self._positions()
        if self.epochs is None:
            # Skipping by arithmetic: batch i starts at position i * size of the endless stream.
            skipped = self.start_batch * size
            epoch, offset = divmod(skipped, len(self.indices))
            stream = itertools.chain(self.epoch_order(epoch)[offset:],
                                     (i for e in itertools.count(epoch + 1) for i in self.epoch_order(e)))
            start = 0
        else:
            start = self.start_batch
        for number, batch in enumerate(iter(lambda: list(itertools.islice(stream, size)), [])):
            if len(batch) < size and self.drop_last:
                return
            if number >= start:
                yield batch

    def rank_batches(self) -> Iterator[list[int]]:
        for batch in self.global_batches():
            mine = batch[self.rank::self.world_size]
            if mine:
                yield mine

    def __iter__(self) -> Iterator[Batch]:
        worker = get_worker_info()
        workers, worker_id = (1, 0) if worker is None else (worker.num_workers, worker.id)
        for number, indices in enumerate(self.rank_batches()):
            if number % workers == worker_id:
                yield collate(self.store, indices, self.config)


def evaluation_batches(store: RecordStore, indices: Sequence[int], config: PoseHeadConfig, batch_size: int = 32) -> Iterator[Batch]:
    """Every record of ``indices`` once, in order."""
    yield from RecordBatches(store, indices, config, batch_size, shuffle=False, epochs=1, drop_last=False)
