"""The pose-head proposal source: providers in parallel, then the head; recorded providers."""

import time

import numpy as np
import pytest
import torch

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.model import PoseHead
from diffwam_exec.posehead.records import RecordStore
from diffwam_exec.posehead.source import (
    PoseHeadSource,
    RecordedFeatureProvider,
    RecordedGeometryProvider,
    describe_condition,
)
from diffwam_exec.sources.proposal import Proposal
from diffwam_exec.sources import Condition, ProposalSource, inference_critical_path_s

CONDITION = Condition("orbit", {"direction": "left", "radius_m": 3.0})


@pytest.fixture(scope="module")
def head_and_store(flash_records):
    records, config = flash_records
    torch.manual_seed(0)
    model = PoseHead(config)
    with torch.no_grad():  # an untrained head hovers; random heads make a real motion to compare
        for parameter in model.heads.parameters():
            parameter.normal_(0.0, 0.3)
    return model, RecordStore(records)


def test_recorded_providers_give_the_heads_answer_for_that_record(head_and_store) -> None:
    model, store = head_and_store
    record_id = store.metadata(7).record_id
    with PoseHeadSource(model, RecordedFeatureProvider(store, model.config), RecordedGeometryProvider(store, model.config)) as source:
        assert isinstance(source, ProposalSource)
        result = source.request(record_id, 12.5, CONDITION)
    assert result.status == "ok" and result.t_capture_s == 12.5
    assert isinstance(result.proposal, Proposal) and len(result.proposal) == 39
    row = store.tensors(7)
    with torch.no_grad():
        from diffwam_exec.posehead.inputs import PoseHeadInputs

        out = model(PoseHeadInputs(*(row[n][None] for n in ("features", "anchor", "noise_levels", "geometry"))))
    np.testing.assert_allclose(result.proposal.poses_cn_ck[:, :3, 3], out.positions_m[0].double().numpy(), atol=1e-5)
    np.testing.assert_allclose(result.proposal.poses_cn_ck[:, :3, :3], out.rotations[0].double().numpy(), atol=1e-5)
    np.testing.assert_array_equal(result.proposal.poses_cn_ck[0], np.eye(4))
    np.testing.assert_allclose(result.proposal.delta_s, np.linspace(0.0, 5.0, 39))
    assert set(result.stage_timings_s) == {"rewrite", "conditioning", "backbone", "geometry", "head"}
    assert inference_critical_path_s(result.stage_timings_s) == pytest.approx(result.latency_s, abs=1e-9)


class SlowFeatures:
    def __init__(self, inner, delay_s: float) -> None:
        self.inner, self.delay_s, self.instructions = inner, delay_s, []

    def predictive_state(self, image, instruction):
        self.instructions.append(instruction)
        time.sleep(self.delay_s)
        return self.inner.predictive_state(image, instruction)


class SlowGeometry:
    def __init__(self, inner, delay_s: float) -> None:
        self.inner, self.delay_s = inner, delay_s

    def geometry_grid(self, image):
        time.sleep(self.delay_s)
        return self.inner.geometry_grid(image)


def test_feature_and_geometry_providers_run_concurrently(head_and_store) -> None:
    model, store = head_and_store
    features = SlowFeatures(RecordedFeatureProvider(store, model.config), 0.3)
    geometry = SlowGeometry(RecordedGeometryProvider(store, model.config), 0.3)
    with PoseHeadSource(model, features, geometry) as source:
        result = source.request(store.metadata(0).record_id, 0.0, CONDITION)
    timings = result.stage_timings_s
    assert result.status == "ok"
    assert timings["backbone"] >= 0.3 and timings["geometry"] >= 0.3
    # In series the two would take 0.6 s before the head could start.
    assert result.latency_s < 0.55 + timings["head"]
    assert features.instructions == ["orbit direction=left radius_m=3"]


def test_provider_failures_and_unknown_records_are_failed_results(head_and_store) -> None:
    model, store = head_and_store
    with PoseHeadSource(model, RecordedFeatureProvider(store, model.config), RecordedGeometryProvider(store, model.config)) as source:
        unknown = source.request("scene-99999/0000", 1.0, CONDITION)
        not_an_id = source.request(np.zeros((4, 4, 3), np.uint8), 1.0, CONDITION)
    assert unknown.status == "failed" and "backbone" in unknown.error and "no record with id" in unknown.error
    assert not_an_id.status == "failed" and "record id" in not_an_id.error
    with pytest.raises(InvalidArgumentError, match="predictive_state"):
        PoseHeadSource(model, object(), RecordedGeometryProvider(store, model.config))  # type: ignore[arg-type]
    with pytest.raises(InvalidArgumentError, match="PoseHeadConfig"):
        PoseHeadSource(torch.nn.Linear(2, 2), RecordedFeatureProvider(store, model.config),
                       RecordedGeometryProvider(store, model.config))


def test_checkpoint_source_and_instruction_text(head_and_store, tmp_path) -> None:
    model, store = head_and_store
    from diffwam_exec.posehead.checkpoints import save_checkpoint

    path = save_checkpoint(tmp_path / "head.pt", kind="posehead", model=model, model_config=model.config)
    features, geometry = RecordedFeatureProvider(store, model.config), RecordedGeometryProvider(store, model.config)
    record_id = store.metadata(3).record_id
    with PoseHeadSource.from_checkpoint(path, features, geometry) as loaded, PoseHeadSource(model, features, geometry) as direct:
        a, b = loaded.request(record_id, 0.0, CONDITION), direct.request(record_id, 0.0, CONDITION)
    np.testing.assert_array_equal(a.proposal.poses_cn_ck, b.proposal.poses_cn_ck)
    assert describe_condition(Condition("approach", {"instruction": "Land on the brown table"})) == "Land on the brown table"
    assert describe_condition(Condition("approach", {"target_c": (1.0, 0.5, 4.0)})) == "approach target_c=(1, 0.5, 4)"
