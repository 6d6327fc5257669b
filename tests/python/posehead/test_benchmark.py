"""The latency protocol: warm-up untimed, requests x passes timed one at a time, distinct requests."""

import runpy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.benchmark import Latency, RequestInputs, measure
from diffwam_exec.posehead.config import PoseHeadConfig

BENCH = Path(__file__).resolve().parents[3] / "tools" / "bench"


class Recorder(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.seen: list[float] = []

    def forward(self, inputs):
        self.seen.append(float(inputs.features.flatten()[0]))
        return inputs


def test_measure_times_every_request_of_every_pass_after_the_warm_up() -> None:
    config = PoseHeadConfig.flash().reduced()
    inputs = RequestInputs(config, requests=4)
    ticks = iter(np.arange(0.0, 1000.0, 0.5))  # every reading of the clock advances 0.5 s
    model = Recorder()
    latency = measure(model, inputs, passes=3, warmup=2, clock=lambda: float(next(ticks)))
    assert latency.samples_ms.shape == (12,) and np.all(latency.samples_ms == 500.0)
    assert len(model.seen) == 2 + 12
    first_pass = model.seen[2:6]
    assert len(set(first_pass)) == 4 and model.seen[6:10] == first_pass  # distinct requests, repeated per pass
    for request in inputs:
        request.validate(config)


def test_percentiles_are_numpys_linear_ones() -> None:
    samples = np.array([5.0, 1.0, 4.0, 2.0, 3.0, 10.0])
    latency = Latency(samples)
    assert latency.p50_ms == pytest.approx(3.5) and latency.p95_ms == pytest.approx(8.75)
    with pytest.raises(InvalidArgumentError):
        measure(Recorder(), RequestInputs(PoseHeadConfig.flash().reduced(), 1), passes=0)


@pytest.mark.e2e
def test_bench_scripts_run_on_a_reduced_head(monkeypatch, capsys) -> None:
    monkeypatch.syspath_prepend(str(BENCH))
    in_git = (BENCH.parents[1] / ".git").exists()  # the baseline is a commit of this checkout
    monkeypatch.setattr(sys, "argv", ["bench_posehead.py", "--size", "reduced", "--requests", "2", "--passes", "1",
                                      *(["--baseline", "HEAD"] if in_git else [])])
    with pytest.raises(SystemExit) as done:
        runpy.run_path(str(BENCH / "bench_posehead.py"), run_name="__main__")
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert "| DiffWAM-Flash | this tree | 84,732 |" in out and "| DiffWAM | this tree | 84,828 |" in out
    if in_git:
        assert "| DiffWAM-Flash | before (HEAD) | 84,732 |" in out and "DiffWAM, this tree against before (HEAD): P50" in out
        agreement = [float(line.split("agree to ")[1].split(" m")[0]) for line in out.splitlines() if "agree to" in line]
        assert len(agreement) == 2 and max(agreement) < 1e-5  # the commit and this tree answer alike
    gpu = runpy.run_path(str(BENCH / "posehead_gpu.py"))
    assert gpu["main"](["--device", "cpu", "--size", "reduced", "--dtype", "bf16", "--variants", "flash",
                        "--requests", "2", "--passes", "1", "--warmup", "1"]) == 0
    out = capsys.readouterr().out
    assert "DiffWAM-Flash (reduced) | cpu | bf16 cast" in out and "| 37.35 | 38.84 |" in out
