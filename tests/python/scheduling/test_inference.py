"""Parallel proposal inference: real concurrency of the two branches (sleep-based fakes, generous
tolerances for a loaded 2-core machine), measured stage timings, what each stage receives,
failures, timeouts, the worker's lifetime, and the pose-head adapter."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from diffwam_exec import Proposal
from diffwam_exec.errors import InvalidArgumentError, NonFiniteError
from diffwam_exec.scheduling.inference import ParallelProposalPipeline, PipelineClosedError, pose_head_callable
from diffwam_exec.scheduling.latency import BACKBONE, CONDITIONING, GEOMETRY, HEAD, REWRITE
from diffwam_exec.sources import SOURCE_STAGES, Condition, ProposalSource, inference_critical_path_s

CONDITION = Condition("forward", {"speed_m_s": 1.0})
IMAGE = np.zeros((4, 6, 3), dtype=np.uint8)
HOVER = Proposal(np.repeat(np.eye(4)[np.newaxis], 39, axis=0))
# Slack for thread wake-ups and sleep overshoot on a loaded machine (s).
SLACK_S = 0.03


def sleeper(seconds: float, value: object = None):
    def stage(*args: object) -> object:
        time.sleep(seconds)
        return value
    return stage


def pipeline(rewrite_s=0.0, conditioning_s=0.0, backbone_s=0.0, geometry_s=0.0, head_s=0.0, **overrides):
    stages = {
        "rewrite": sleeper(rewrite_s, "prompt"),
        "condition_stage": sleeper(conditioning_s, "conditioning"),
        "backbone": sleeper(backbone_s, "features"),
        "geometry": sleeper(geometry_s, "geometry"),
        "head": sleeper(head_s, HOVER),
    }
    options = {key: overrides.pop(key) for key in ("timeout_s", "clock", "n_poses") if key in overrides}
    stages.update(overrides)
    return ParallelProposalPipeline(**stages, **options)


def fail_first_call(stage, message: str):
    calls = []

    def flaky(*args: object) -> object:
        calls.append(args)
        if len(calls) == 1:
            raise RuntimeError(message)
        return stage(*args)
    return flaky


def geometry_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("diffwam-geometry")]


def test_is_a_proposal_source():
    with pipeline() as source:
        assert isinstance(source, ProposalSource)


def test_branches_run_concurrently():
    threads = {}

    def backbone(image, conditioning):
        threads["backbone"] = threading.get_ident()
        time.sleep(0.2)
        return "features"

    def geometry(image):
        threads["geometry"] = threading.get_ident()
        time.sleep(0.2)
        return "geometry"

    with pipeline(head_s=0.02, backbone=backbone, geometry=geometry) as source:
        start = time.perf_counter()
        result = source.request(IMAGE, 12.5, CONDITION)
        wall_s = time.perf_counter() - start

    assert result.status == "ok", result.error
    assert result.t_capture_s == 12.5
    assert threads["backbone"] == threading.get_ident() != threads["geometry"]
    t = result.stage_timings_s
    assert set(t) == set(SOURCE_STAGES)
    assert t[BACKBONE] >= 0.2 and t[GEOMETRY] >= 0.2 and t[HEAD] >= 0.02
    serial_s = sum(t.values())
    assert serial_s >= 0.42
    # Overlapped: ~0.22 s, far from the 0.42 s of running the stages one after the other.
    assert 0.22 <= result.latency_s < 0.35
    assert abs(inference_critical_path_s(t) - result.latency_s) < SLACK_S
    assert abs(result.latency_s - wall_s) < SLACK_S


def test_longer_geometry_is_the_critical_branch():
    with pipeline(backbone_s=0.05, geometry_s=0.3, head_s=0.01) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
    assert result.status == "ok", result.error
    t = result.stage_timings_s
    prediction_s = t[REWRITE] + t[CONDITIONING] + t[BACKBONE]
    assert t[GEOMETRY] >= 0.3 > prediction_s + 0.1
    assert result.latency_s == pytest.approx(t[GEOMETRY] + t[HEAD], abs=1e-9)
    assert 0.31 <= result.latency_s < 0.3 + 0.01 + 0.1


def test_prediction_stages_are_timed_one_after_another():
    with pipeline(rewrite_s=0.05, conditioning_s=0.05, backbone_s=0.1) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
    t = result.stage_timings_s
    assert t[REWRITE] >= 0.05 and t[CONDITIONING] >= 0.05 and t[BACKBONE] >= 0.1
    assert 0.2 <= result.latency_s < 0.2 + 0.1


def test_each_stage_receives_the_outputs_it_depends_on():
    received: dict[str, tuple] = {}
    outputs = {name: object() for name in SOURCE_STAGES}

    def recorder(name: str, value: object):
        def stage(*args: object) -> object:
            received[name] = args
            return value
        return stage

    with ParallelProposalPipeline(
        rewrite=recorder(REWRITE, outputs[REWRITE]),
        condition_stage=recorder(CONDITIONING, outputs[CONDITIONING]),
        backbone=recorder(BACKBONE, outputs[BACKBONE]),
        geometry=recorder(GEOMETRY, outputs[GEOMETRY]),
        head=recorder(HEAD, HOVER),
    ) as source:
        result = source.request(IMAGE, 0.0, CONDITION)

    assert result.status == "ok" and result.proposal is HOVER
    assert received[REWRITE][0] is IMAGE and received[REWRITE][1] is CONDITION
    assert received[CONDITIONING] == (outputs[REWRITE],)
    assert received[BACKBONE][0] is IMAGE and received[BACKBONE][1] is outputs[CONDITIONING]
    assert received[GEOMETRY][0] is IMAGE and len(received[GEOMETRY]) == 1
    assert received[HEAD][0] is outputs[BACKBONE] and received[HEAD][1] is outputs[GEOMETRY]


def test_injected_clock_times_every_stage():
    now = [1e9]  # a large epoch: timings are still exact differences

    def advancing(seconds: float, value: object):
        def stage(*args: object) -> object:
            now[0] += seconds
            return value
        return stage

    with pipeline(
        rewrite=advancing(1.0, "prompt"), condition_stage=advancing(2.0, "c"), backbone=advancing(3.0, "z"),
        geometry=lambda image: "g", head=advancing(0.5, HOVER), clock=lambda: now[0],
    ) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
    t = result.stage_timings_s
    assert (t[REWRITE], t[CONDITIONING], t[BACKBONE], t[HEAD]) == (1.0, 2.0, 3.0, 0.5)
    assert 0.0 <= t[GEOMETRY] <= 6.0  # read on the worker whenever it got there
    assert result.latency_s == 6.5


@pytest.mark.parametrize("stage_name", SOURCE_STAGES)
def test_a_failing_stage_fails_the_request_and_the_next_one_works(stage_name):
    keyword = {REWRITE: "rewrite", CONDITIONING: "condition_stage", BACKBONE: "backbone",
               GEOMETRY: "geometry", HEAD: "head"}[stage_name]
    defaults = {"rewrite": "prompt", "condition_stage": "c", "backbone": "z", "geometry": "g", "head": HOVER}
    flaky = fail_first_call(sleeper(0.0, defaults[keyword]), "device lost")
    with pipeline(**{keyword: flaky}) as source:
        failed = source.request(IMAGE, 1.0, CONDITION)
        again = source.request(IMAGE, 2.0, CONDITION)
    assert failed.status == "failed" and failed.proposal is None
    assert stage_name in failed.error and "RuntimeError: device lost" in failed.error
    assert failed.stage_timings_s == {}
    assert again.status == "ok", again.error


def test_a_failed_prediction_branch_still_collects_geometry():
    geometry_done = threading.Event()

    def geometry(image):
        time.sleep(0.15)
        geometry_done.set()
        return "g"

    def backbone(image, conditioning):
        raise MemoryError("out of device memory")

    with pipeline(backbone=backbone, geometry=geometry) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
        assert geometry_done.is_set()  # not left running behind the failed result
    assert result.status == "failed" and "MemoryError" in result.error
    assert result.latency_s >= 0.15


def test_a_failed_geometry_does_not_wait_for_anything_else():
    def geometry(image):
        raise ValueError("no depth")

    with pipeline(backbone_s=0.1, geometry=geometry) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
    assert result.status == "failed" and "geometry" in result.error and "no depth" in result.error
    assert 0.1 <= result.latency_s < 0.1 + 0.1


@pytest.mark.parametrize(
    ("returned", "message"),
    [("not a proposal", "not a Proposal"), (Proposal(np.repeat(np.eye(4)[np.newaxis], 5, axis=0)), "5 poses")],
)
def test_a_head_without_a_39_pose_proposal_fails(returned, message):
    with pipeline(head=lambda features, geometry: returned) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
    assert result.status == "failed" and message in result.error


def test_hung_geometry_times_out_and_the_pipeline_recovers():
    release = threading.Event()
    calls = []

    def geometry(image):
        calls.append(image)
        if len(calls) == 1:
            release.wait(timeout=5.0)  # hangs until the test lets it go (bounded, for safety)
        return "g"

    with pipeline(geometry=geometry, timeout_s=0.2) as source:
        hung = source.request(IMAGE, 0.0, CONDITION)
        # The second request's geometry queues behind the hung call: it times out as well.
        queued = source.request(IMAGE, 1.0, CONDITION)
        release.set()
        recovered = source.request(IMAGE, 2.0, CONDITION)

    for result in (hung, queued):
        assert result.status == "timeout" and result.proposal is None
        assert "geometry not ready" in result.error
        assert 0.2 <= result.latency_s < 0.2 + 0.2
        assert GEOMETRY not in result.stage_timings_s and BACKBONE in result.stage_timings_s
    assert recovered.status == "ok", recovered.error
    assert len(calls) == 3


def test_a_late_prediction_branch_is_a_timeout():
    with pipeline(backbone_s=0.15, timeout_s=0.05) as source:
        result = source.request(IMAGE, 0.0, CONDITION)
    assert result.status == "timeout" and "ready after" in result.error
    assert result.latency_s >= 0.15
    assert set(result.stage_timings_s) == set(SOURCE_STAGES)


def test_a_generous_timeout_does_not_fire():
    with pipeline(backbone_s=0.05, geometry_s=0.05, timeout_s=2.0) as source:
        assert source.request(IMAGE, 0.0, CONDITION).status == "ok"


def test_close_joins_the_worker_and_refuses_later_requests():
    before = len(geometry_threads())
    with pipeline(geometry_s=0.05) as source:
        source.request(IMAGE, 0.0, CONDITION)
        assert len(geometry_threads()) == before + 1
    assert len(geometry_threads()) == before
    with pytest.raises(PipelineClosedError):
        source.request(IMAGE, 0.0, CONDITION)


def test_bad_arguments_raise():
    with pytest.raises(InvalidArgumentError, match="backbone"):
        pipeline(backbone="not callable")
    for timeout_s in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(InvalidArgumentError, match="timeout_s"):
            pipeline(timeout_s=timeout_s)
    with pytest.raises(InvalidArgumentError, match="n_poses"):
        pipeline(n_poses=1)
    with pipeline() as source:
        with pytest.raises(NonFiniteError):
            source.request(IMAGE, math.nan, CONDITION)
        with pytest.raises(InvalidArgumentError, match="Condition"):
            source.request(IMAGE, 0.0, "fly forward")


# --------------------------------------------------------------------------------------------
# Pose-head adapter


@pytest.fixture(scope="module")
def pose_head():
    torch = pytest.importorskip("torch")
    from diffwam_exec.posehead import PoseHead, PoseHeadConfig
    from diffwam_exec.posehead.synthetic import SyntheticTask

    config = PoseHeadConfig.flash().reduced()
    torch.manual_seed(0)
    model = PoseHead(config)
    with torch.no_grad():  # an untrained head proposes hovering; random heads give a real motion
        for parameter in model.heads.parameters():
            parameter.normal_(0.0, 0.5)
    inputs, _, _ = SyntheticTask(config).sample(2, torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = model(inputs)
    return model, inputs, expected


def test_pose_head_callable_returns_the_first_batch_element(pose_head):
    model, inputs, expected = pose_head
    head = pose_head_callable(model)
    proposal = head((inputs.features, inputs.anchor, inputs.noise_levels), inputs.geometry)
    assert isinstance(proposal, Proposal) and len(proposal) == 39
    np.testing.assert_array_equal(proposal.poses_cn_ck[0], np.eye(4))
    np.testing.assert_allclose(proposal.delta_s, expected.time_offsets_s.numpy())
    reference = expected.poses()[0].double().numpy()
    np.testing.assert_allclose(proposal.poses_cn_ck, reference, atol=1e-5)
    assert np.abs(proposal.poses_cn_ck[-1, :3, 3]).max() > 1e-2  # a motion, not the hover
    assert not np.allclose(proposal.poses_cn_ck, expected.poses()[1].double().numpy(), atol=1e-5)


def test_pose_head_callable_adds_the_batch_axis_to_provider_outputs(pose_head):
    model, inputs, expected = pose_head
    head = pose_head_callable(model)
    # What FeatureProvider / GeometryProvider return: no batch axis, numpy welcome.
    features = tuple(x[0].numpy() for x in (inputs.features, inputs.anchor, inputs.noise_levels))
    proposal = head(features, inputs.geometry[0].numpy())
    # float32 kernels round differently at batch 1 and 2: metre-scale positions agree to ~1e-5.
    np.testing.assert_allclose(proposal.poses_cn_ck, expected.poses()[0].double().numpy(), rtol=1e-4, atol=1e-4)


def test_pose_head_as_the_pipeline_head(pose_head):
    model, inputs, _ = pose_head
    features = (inputs.features, inputs.anchor, inputs.noise_levels)
    with pipeline(backbone=lambda image, c: features, geometry=lambda image: inputs.geometry,
                  head=pose_head_callable(model)) as source:
        ok = source.request(IMAGE, 3.0, CONDITION)
    with pipeline(backbone=lambda image, c: features, geometry=lambda image: inputs.geometry[:, :1],
                  head=pose_head_callable(model)) as source:
        bad = source.request(IMAGE, 3.0, CONDITION)
    assert ok.status == "ok" and len(ok.proposal) == 39
    assert bad.status == "failed" and "head" in bad.error and "InvalidSizeError" in bad.error


def test_pose_head_callable_rejects_a_bare_tensor(pose_head):
    model, inputs, _ = pose_head
    with pytest.raises(InvalidArgumentError, match="triple"):
        pose_head_callable(model)(inputs.features, inputs.geometry)
