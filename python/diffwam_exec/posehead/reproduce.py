"""The head against its baselines, reproduced with seeds and intervals (``posehead reproduce``).

One command runs the whole comparison of docs/POSEHEAD.md ("Results"):

* **tasks**: the synthetic task (``synthetic_records``: three independently moving distractor
  objects per record, which a readout that averages cells cannot separate from the camera's
  motion) and its **control** without distractors, each a fixed set of records with its own
  three-way scene split (``split.json``);
* **methods**: the reduced pose head (``PoseHeadConfig.flash().reduced()``), the MLP readout on
  the same features and geometry, and the mean trajectory (fitted, no seed);
* **seeds**: each trained method once per seed (initialisation and data order), at the paper's
  peak learning rate (1e-4); on the distractor task both also at ``ablation_lr`` (1e-3), a stated
  ablation: the reduced head is ~900x smaller than the paper's and trains for far fewer updates;
* **scores**: the test scenes of each run's checkpoint (never trained or selected on), the
  columns of tab:baselines; per configuration the mean over seeds with a 95 % Student-t
  interval (``interval``).

The runs go to a pool of ``workers`` processes with one torch thread each. ``results.json`` in
the output folder holds every run's scores; ``--write-docs`` puts the table into
docs/POSEHEAD.md (between ``<!-- reproduce:start -->`` and ``<!-- reproduce:end -->``) and the
figure into docs/figures/posehead_reproduce.png.

What this is not: the paper's accuracy needs the MiniMax H3 backbone's predictive features and
the real distillation records, which are not available here; these are synthetic features with a
known structure, at a CPU-sized width. ``--full`` runs the paper's schedule (20,000 updates,
batch 32, 1,000 warm-up) on more scenes, for a GPU.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from diffwam_exec.errors import InvalidArgumentError

TASKS = {"distractors": 3, "control": 0}
"""Task name: distractor objects per record."""
METHODS = ("head", "mlp")
METRICS = (("rmse_m", "RMSE (m)"), ("ade_m", "ADE (m)"), ("fde_m", "FDE (m)"), ("roe_deg", "RoE (deg)"),
           ("success_rate", "SR (%)"))
DOCS = Path(__file__).resolve().parents[3] / "docs"


@dataclass(frozen=True)
class ReproduceConfig:
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    scenes: int = 100
    records_per_scene: int = 16
    steps: int = 800
    batch_size: int = 16
    warmup_steps: int = 40
    peak_lr: float = 1e-4
    """The paper's peak learning rate."""
    ablation_lr: float | None = 1e-3
    """Both trained methods also at this rate, on the distractor task (None: no ablation)."""
    workers: int = 2
    device: str = "cpu"

    def __post_init__(self) -> None:
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise InvalidArgumentError(f"seeds must be distinct and at least one, got {self.seeds}")
        for name in ("scenes", "records_per_scene", "steps", "batch_size", "workers"):
            if getattr(self, name) < 1:
                raise InvalidArgumentError(f"{name} must be >= 1, got {getattr(self, name)}")

    @classmethod
    def full(cls, **overrides: object) -> "ReproduceConfig":
        """The paper's schedule (20,000 updates, batch 32, 1,000 warm-up) on 400 scenes, on a GPU."""
        return cls(**{"scenes": 400, "records_per_scene": 20, "steps": 20_000, "batch_size": 32,
                      "warmup_steps": 1_000, "device": "cuda", **overrides})  # type: ignore[arg-type]


@dataclass(frozen=True)
class Run:
    task: str
    method: str
    lr: float | None
    seed: int | None

    @property
    def name(self) -> str:
        lr = "" if self.lr is None else f"-lr{self.lr:g}"
        seed = "" if self.seed is None else f"-seed{self.seed}"
        return f"{self.task}-{self.method}{lr}{seed}"


def planned_runs(config: ReproduceConfig) -> list[Run]:
    runs = []
    for task in TASKS:
        for seed in config.seeds:
            runs += [Run(task, method, config.peak_lr, seed) for method in METHODS]
        if config.ablation_lr is not None and task == "distractors":
            runs += [Run(task, method, config.ablation_lr, seed) for seed in config.seeds for method in METHODS]
    return runs


def interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """(mean, half-width) of the Student-t interval of the mean; half-width NaN for one value."""
    from scipy import stats

    data = np.asarray(values, dtype=np.float64)
    if data.size == 0:
        raise InvalidArgumentError("interval of no values")
    mean = float(np.mean(data))
    if data.size == 1:
        return mean, math.nan
    half = float(stats.t.ppf(0.5 + confidence / 2.0, data.size - 1) * np.std(data, ddof=1) / math.sqrt(data.size))
    return mean, half


def _head_config():
    from diffwam_exec.posehead.config import PoseHeadConfig

    return PoseHeadConfig.flash().reduced()


def _generate(directory: Path, distractors: int, config: ReproduceConfig) -> Path:
    from diffwam_exec.posehead.records import RecordStore, write_shards
    from diffwam_exec.posehead.splits import write_split_manifest
    from diffwam_exec.posehead.synthetic_records import SyntheticRecordConfig, SyntheticRecordGenerator

    if (directory / "split.json").is_file():
        return directory  # a finished generation (the manifest is written last)
    generator = SyntheticRecordGenerator(SyntheticRecordConfig.for_head(_head_config(), distractors=distractors))
    write_shards(directory, generator.records(config.scenes, config.records_per_scene), feature_dtype="float16")
    write_split_manifest(RecordStore(directory))
    return directory


def _scores(checkpoint: Path, records: Path, device: str) -> dict:
    from diffwam_exec.posehead.evaluate import evaluate_checkpoint
    from diffwam_exec.posehead.records import RecordStore

    _, result = evaluate_checkpoint(checkpoint, RecordStore(records), "test", device=device)
    row = {k: v for k, v in result.as_json().items() if k != "by_family"}
    return {**row, "test_scenes": len({p.metadata.scene_id for p in result.predictions})}


def _run(run: Run, records: str, out: str, config: ReproduceConfig) -> dict:
    """One training and its test scores, in a worker process (one torch thread)."""
    import time

    import torch

    from diffwam_exec.posehead.train import TrainConfig, fit_mean_baseline, train

    torch.set_num_threads(1)
    started = time.perf_counter()
    checkpoint = Path(out) / run.name / "final.pt"
    timing = checkpoint.with_name("seconds.json")  # the training time of a run kept from an earlier invocation
    if run.method == "mean":
        fit_mean_baseline(records, _head_config(), checkpoint)
    elif not (checkpoint.is_file() and timing.is_file()):  # a finished run is kept: an interrupted reproduce continues
        train_config = TrainConfig(model_kind="posehead" if run.method == "head" else "mlp", steps=config.steps,
                                   batch_size=config.batch_size, peak_lr=float(run.lr), warmup_steps=config.warmup_steps,
                                   seed=int(run.seed), checkpoint_every=0, progress=False, device=config.device,
                                   precision="fp32" if config.device == "cpu" else "auto")
        # S1 without prepared blocks: the front end and factorized blocks are trained, not random.
        head = replace(_head_config(), frozen_blocks=())
        train(records, checkpoint.parent, head, train_config)
        timing.write_text(json.dumps({"train_s": time.perf_counter() - started}))
    train_s = json.loads(timing.read_text())["train_s"] if timing.is_file() else 0.0
    scores = _scores(checkpoint, Path(records), config.device)
    return {**asdict(run), "name": run.name, **scores, "seconds": train_s, "score_s": time.perf_counter() - started}


def reproduce(config: ReproduceConfig, out: str | os.PathLike, log=print) -> list[dict]:
    """Generate the two tasks' records (once), run every planned configuration in the pool, and
    write ``results.json``. Returns the per-run rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    records = {task: _generate(out / f"records-{task}", distractors, config) for task, distractors in TASKS.items()}
    runs = [Run(task, "mean", None, None) for task in TASKS] + planned_runs(config)
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=config.workers, mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(_run, run, str(records[run.task]), str(out / "runs"), config) for run in runs]
        for future in futures:
            row = future.result()
            rows.append(row)
            log(f"{row['name']}: test RMSE {row['rmse_m']:.3f} m, RoE {row['roe_deg']:.2f} deg ({row['seconds']:.0f} s)")
    (out / "results.json").write_text(json.dumps({"config": asdict(config), "runs": rows}, indent=1))
    return rows


def _groups(rows: Sequence[dict]) -> dict[tuple[str, str, float | None], list[dict]]:
    groups: dict[tuple[str, str, float | None], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["task"], row["method"], row["lr"]), []).append(row)
    return groups


METHOD_NAMES = {"head": "DiffWAM-Flash head (reduced)", "mlp": "MLP readout", "mean": "mean trajectory"}


def table(rows: Sequence[dict]) -> str:
    """Markdown: per task, method and learning rate, mean +- 95 % interval over the seeds."""
    header = ("| task | method | peak LR | seeds | " + " | ".join(label for _, label in METRICS) + " |\n"
              "|---|---|---:|---:|" + "---:|" * len(METRICS))
    lines = [header]
    for (task, method, lr), group in _groups(rows).items():
        cells = []
        for key, _ in METRICS:
            scale = 100.0 if key == "success_rate" else 1.0
            mean, half = interval([scale * r[key] for r in group])
            cells.append(f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}")
        lines.append(f"| {task} | {METHOD_NAMES[method]} | {'-' if lr is None else f'{lr:g}'} | {len(group)} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(rows: Sequence[dict], path: str | os.PathLike) -> Path:
    """Test RMSE and RoE per configuration: each seed a dot, the mean with its 95 % interval."""
    from diffwam_exec.posehead.figures import _pyplot, _save

    plt = _pyplot()
    groups = _groups(rows)
    labels = [f"{task}\n{method}" + ("" if lr is None else f"\nLR {lr:g}") for task, method, lr in groups]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for axis, (key, label) in zip(axes, METRICS[:1] + METRICS[3:4]):
        for x, group in enumerate(groups.values()):
            values = [r[key] for r in group]
            axis.plot([x] * len(values), values, "o", color="0.6", ms=4)
            mean, half = interval(values)
            axis.errorbar([x], [mean], yerr=None if math.isnan(half) else [half], fmt="s", color="C0", capsize=5, ms=6)
        axis.set_xticks(range(len(labels)), labels, fontsize=7)
        axis.set(ylabel=f"test {label}", title=f"test {label}: seeds (grey), mean and 95 % interval (blue)")
        axis.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return _save(fig, path)


def write_docs(rows: Sequence[dict], config: ReproduceConfig, seconds: float, command: str) -> list[Path]:
    """The table into docs/POSEHEAD.md (between its reproduce markers), the figure into docs/figures."""
    import platform

    start, end = "<!-- reproduce:start -->", "<!-- reproduce:end -->"
    scenes = ", ".join(f"{task} {count}" for task, count in {r["task"]: r["test_scenes"] for r in rows}.items())
    body = (f"Command: `{command}` ({len(config.seeds)} seeds, {config.steps} updates of batch {config.batch_size}, "
            f"{config.warmup_steps} warm-up, {config.scenes} scenes x {config.records_per_scene} records per task, "
            f"test scenes: {scenes}; {config.workers} worker processes of one thread on {platform.machine()}, "
            f"{os.cpu_count()} cores: training took {sum(r['seconds'] for r in rows) / 60:.1f} min of worker time, "
            f"the command {seconds / 60:.1f} min of wall time). Mean ± 95 % Student-t interval over the seeds, on "
            "each run's test scenes.\n\n" + table(rows) + "\n\n![seeds](figures/posehead_reproduce.png)")
    path = DOCS / "POSEHEAD.md"
    text = path.read_text()
    if start not in text:
        raise InvalidArgumentError(f"{path}: no {start} marker")
    head, rest = text.split(start, 1)
    path.write_text(head + start + "\n" + body + "\n" + end + rest.split(end, 1)[1])
    return [path, figure(rows, DOCS / "figures" / "posehead_reproduce.png")]
