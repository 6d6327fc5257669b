"""Record shards, the streaming batches and the scene split, against the generator's own arrays."""

import json
import numpy as np
import pytest
import torch

from diffwam_exec.errors import EmptyError, InvalidArgumentError, InvalidSizeError, NonFiniteError, OutOfRangeError
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.dataset import RecordBatches, evaluation_batches
from diffwam_exec.posehead.records import (
    PoseRecord,
    RecordFormatError,
    RecordMetadata,
    RecordStore,
    ShardWriter,
    write_shards,
)
from diffwam_exec.posehead.splits import (
    PARTITIONS,
    SplitSpec,
    make_split,
    read_split_manifest,
    scene_fraction,
    split_spec_for,
    write_split_manifest,
    nested_subset,
    scene_split,
)
from diffwam_exec.posehead.synthetic_records import SyntheticRecordConfig, SyntheticRecordGenerator

TAPS = (3, 15, 25, 35)
GENERATOR = SyntheticRecordGenerator(SyntheticRecordConfig(dit_blocks=TAPS, schedule_indices=(0, 1, 2, 3)))


@pytest.fixture(scope="module")
def records() -> list[PoseRecord]:
    return list(GENERATOR.records(scenes=6, records_per_scene=3))


@pytest.fixture(scope="module")
def store(records, tmp_path_factory) -> RecordStore:
    directory = tmp_path_factory.mktemp("records")
    paths = write_shards(directory, records, records_per_shard=7)
    assert [p.name for p in paths] == ["shard-00000.safetensors", "shard-00001.safetensors", "shard-00002.safetensors"]
    return RecordStore(directory)


def test_shards_round_trip_every_array_and_the_metadata(records, store) -> None:
    assert len(store) == len(records) == 18
    for index, original in enumerate(records):
        loaded = store.record(index)
        assert loaded.metadata == original.metadata
        assert loaded.schedule_indices == (0, 1, 2, 3) and loaded.dit_blocks == TAPS
        for name in ("features", "anchor", "noise_levels", "geometry", "teacher_rotations", "teacher_positions_m",
                     "time_offsets_s"):
            np.testing.assert_array_equal(getattr(loaded, name), np.asarray(getattr(original, name), dtype=np.float32))
    assert store.index_of(records[10].metadata.record_id) == 10


def test_float16_shards_hold_features_to_half_precision(records, tmp_path) -> None:
    write_shards(tmp_path, records[:4], feature_dtype="float16")
    loaded = RecordStore(tmp_path).record(2)
    expected = records[2].features
    np.testing.assert_allclose(loaded.features, expected, rtol=1e-3, atol=1e-3)
    assert not np.array_equal(loaded.features, expected)  # really stored in 16 bits
    np.testing.assert_array_equal(loaded.teacher_positions_m, records[2].teacher_positions_m.astype(np.float32))


def test_tensors_select_states_and_taps_by_number_in_the_order_asked(records, store) -> None:
    row = store.tensors(5, schedule_indices=(2, 0), dit_blocks=(35, 3))
    original = records[5]
    expected = original.features[[2, 0]][:, [3, 0]]
    np.testing.assert_array_equal(row["features"].numpy(), expected)
    np.testing.assert_array_equal(row["anchor"].numpy(), original.anchor[[2, 0]][:, [3, 0]])
    np.testing.assert_array_equal(row["noise_levels"].numpy(), original.noise_levels[[2, 0]])
    with pytest.raises(InvalidArgumentError, match=r"missing schedule indices \[\] / DiT blocks \[5, 7\]"):
        store.tensors(5, dit_blocks=(3, 5, 7))


SPEC = SplitSpec(validation_fraction=0.2, test_fraction=0.3)


def test_scene_split_keeps_scenes_whole_and_depends_only_on_the_scene_id(store, records, tmp_path) -> None:
    split = scene_split(store, SPEC)
    scenes = {side: {store.metadata(i).scene_id for i in split[side]} for side in PARTITIONS}
    assert all(scenes.values())
    assert not (scenes["train"] & scenes["validation"] or scenes["train"] & scenes["test"]
                or scenes["validation"] & scenes["test"])
    assert sorted(split["train"] + split["validation"] + split["test"]) == list(range(len(store)))
    for side in PARTITIONS:  # the rule itself, from the scene id's hash
        for scene in scenes[side]:
            fraction = scene_fraction(scene)
            expected = "test" if fraction < 0.3 else "validation" if fraction < 0.5 else "train"
            assert side == expected, scene
    # The same scenes, written in another order and other shards, fall on the same sides.
    write_shards(tmp_path, reversed(records), records_per_shard=5)
    other = RecordStore(tmp_path)
    other_split = scene_split(other, SPEC)
    for side in PARTITIONS:
        assert {other.metadata(i).scene_id for i in other_split[side]} == scenes[side]


def test_the_split_manifest_is_the_records_one_split(records, tmp_path) -> None:
    write_shards(tmp_path, records, records_per_shard=7)  # its own copy: the manifest goes beside the shards
    store = RecordStore(tmp_path)
    assert read_split_manifest(store) is None
    assert split_spec_for(store) == SplitSpec() and split_spec_for(store, 0.2, 0.3) == SPEC
    path = write_split_manifest(store, SPEC)
    assert path == store.paths[0].parent / "split.json"
    manifest = json.loads(path.read_text())
    assert manifest["scenes"] == make_split(store, SPEC).scenes and manifest["test_fraction"] == 0.3
    assert read_split_manifest(store) == SPEC and split_spec_for(store) == SPEC
    assert split_spec_for(store, test_fraction=0.3) == SPEC
    with pytest.raises(InvalidArgumentError, match=r"split has test_fraction 0.3, not 0.2"):
        split_spec_for(store, test_fraction=0.2)
    with pytest.raises(InvalidArgumentError, match="already split"):
        write_split_manifest(store, SplitSpec())
    for bad in (dict(validation_fraction=0.0), dict(test_fraction=1.0), dict(validation_fraction=0.5, test_fraction=0.5)):
        with pytest.raises(InvalidArgumentError):
            SplitSpec(**bad)


def test_nested_training_subsets(store) -> None:
    indices = list(range(40))
    small, large = nested_subset(indices, 5, seed=3), nested_subset(indices, 20, seed=3)
    assert large[:5] == small and len(set(large)) == 20
    assert sorted(nested_subset(indices, None, seed=3)) == indices
    with pytest.raises(OutOfRangeError):
        nested_subset(indices, 41)
    split = make_split(store, SPEC, train_records=3)
    assert len(split.train) == 3 and set(split.train) <= set(scene_split(store, SPEC)["train"])


def head(**overrides) -> PoseHeadConfig:
    return PoseHeadConfig.diffwam().reduced(**{"dit_blocks": (15, 25, 35), **overrides})


def test_batches_cover_each_epoch_once_in_a_seeded_order(store) -> None:
    indices = list(range(18))
    data = RecordBatches(store, indices, head(), batch_size=4, seed=1, epochs=2)
    batches = list(data.global_batches())
    flat = [i for b in batches for i in b]
    assert len(batches) == 9 and all(len(b) == 4 for b in batches)  # 36 positions, 2 epochs
    assert sorted(flat[:18]) == indices and sorted(flat[18:36]) == indices
    assert flat[:18] != flat[18:36]  # a new permutation per epoch
    assert list(RecordBatches(store, indices, head(), batch_size=4, seed=1, epochs=2).global_batches()) == batches
    assert list(RecordBatches(store, indices, head(), batch_size=4, seed=2, epochs=2).global_batches()) != batches


def test_start_batch_and_ranks_reproduce_the_uninterrupted_stream(store) -> None:
    indices = list(range(18))
    endless = RecordBatches(store, indices, head(), batch_size=6, seed=0)
    first = [b for _, b in zip(range(10), endless.global_batches())]
    resumed = RecordBatches(store, indices, head(), batch_size=6, seed=0, start_batch=7)
    assert [b for _, b in zip(range(3), resumed.global_batches())] == first[7:10]
    ranks = [RecordBatches(store, indices, head(), batch_size=3, seed=0, rank=r, world_size=2) for r in (0, 1)]
    shares = [[b for _, b in zip(range(10), r.rank_batches())] for r in ranks]
    for number in range(10):
        assert sorted(shares[0][number] + shares[1][number]) == sorted(first[number])
        assert not set(shares[0][number]) & set(shares[1][number])


def test_batches_carry_the_selected_tensors_and_metadata(store, records) -> None:
    config = head(schedule_indices=(1, 3))
    batch = next(iter(RecordBatches(store, [4, 9, 2], config, batch_size=3, shuffle=False, epochs=1)))
    assert batch.indices == (4, 9, 2)
    assert batch.inputs.features.shape == (3, 2, 3, 39, 3, 4, 24)
    np.testing.assert_array_equal(batch.inputs.features[1].numpy(), records[9].features[[1, 3]][:, [1, 2, 3]])
    np.testing.assert_array_equal(batch.teacher_positions_m[2].numpy(), records[2].teacher_positions_m.astype(np.float32))
    assert batch.metadata[0] == records[4].metadata
    batch.inputs.validate(config)
    evaluation = list(evaluation_batches(store, list(range(18)), config, batch_size=5))
    assert [len(b) for b in evaluation] == [5, 5, 5, 3]


def test_data_loader_workers_keep_the_batch_order(store) -> None:
    data = RecordBatches(store, list(range(18)), head(), batch_size=4, seed=0, epochs=1)
    expected = [list(b) for b in data.rank_batches()]
    loader = torch.utils.data.DataLoader(data, batch_size=None, num_workers=2)
    assert [list(b.indices) for b in loader] == expected


def test_layout_mismatch_and_bad_requests_are_typed_errors(store) -> None:
    with pytest.raises(InvalidSizeError, match="feature_grid_hw"):
        RecordBatches(store, [0, 1], head(feature_grid_hw=(2, 4)), batch_size=1)
    with pytest.raises(InvalidArgumentError, match="DiT blocks"):
        RecordBatches(store, [0, 1], head(dit_blocks=(23, 25, 27)), batch_size=1)
    with pytest.raises(EmptyError, match="cannot fill one global batch"):
        RecordBatches(store, [0, 1], head(), batch_size=2, world_size=2)
    with pytest.raises(OutOfRangeError):
        store.record(18)
    with pytest.raises(InvalidArgumentError, match="no record with id"):
        store.index_of("scene-99999/0000")


def test_writer_and_reader_reject_bad_records_and_files(records, tmp_path) -> None:
    good = records[0]
    kwargs = {name: getattr(good, name) for name in ("features", "anchor", "noise_levels", "geometry", "teacher_rotations",
                                                      "teacher_positions_m", "time_offsets_s", "metadata",
                                                      "schedule_indices", "dit_blocks")}
    with pytest.raises(InvalidSizeError, match=r"anchor: expected shape \(4, 4, 1, 3, 4, 24\)"):
        PoseRecord(**{**kwargs, "anchor": good.anchor[:, :, :, :2]})
    bad = good.teacher_positions_m.copy()
    bad[3, 1] = np.nan
    with pytest.raises(NonFiniteError, match="teacher_positions_m"):
        PoseRecord(**{**kwargs, "teacher_positions_m": bad})
    with pytest.raises(OutOfRangeError, match="noise_levels"):
        PoseRecord(**{**kwargs, "noise_levels": good.noise_levels + 1.0})
    with pytest.raises(InvalidArgumentError, match="environment"):
        RecordMetadata("r", "s", "f", "t", "underwater", "")  # type: ignore[arg-type]
    writer = ShardWriter(tmp_path / "a")
    writer.add(good)
    with pytest.raises(InvalidArgumentError, match="duplicate record id"):
        writer.add(good)
    writer.close()
    with pytest.raises(InvalidArgumentError, match="already holds record shards"):
        ShardWriter(tmp_path / "a")
    not_a_shard = tmp_path / "b" / "shard-00000.safetensors"
    not_a_shard.parent.mkdir()
    not_a_shard.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    with pytest.raises(RecordFormatError):
        RecordStore(not_a_shard.parent)
    from safetensors.torch import save_file

    foreign = tmp_path / "c.safetensors"
    save_file({"features": torch.zeros(1)}, str(foreign), metadata={"format": "something-else"})
    with pytest.raises(RecordFormatError, match="not a diffwam-posehead-records shard"):
        RecordStore(foreign)
    (tmp_path / "empty").mkdir()
    with pytest.raises(EmptyError, match="no record shards"):
        RecordStore(tmp_path / "empty")


def test_shard_header_is_plain_json(store) -> None:
    from safetensors import safe_open

    with safe_open(str(store.paths[0]), framework="pt") as handle:
        header = handle.metadata()
    assert header["format"] == "diffwam-posehead-records" and header["version"] == "1"
    assert json.loads(header["layout"])["dit_blocks"] == list(TAPS)
    assert [m["record_id"] for m in json.loads(header["records"])] == [store.metadata(i).record_id for i in range(7)]
