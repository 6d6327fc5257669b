"""Command line of the pose head: ``generate``, ``train``, ``evaluate``.

    python -m diffwam_exec.posehead.cli generate --out DIR [--scenes 100 --records-per-scene 20 ...]
    python -m diffwam_exec.posehead.cli train --records DIR --out RUN [--variant flash ...]
    torchrun --nproc-per-node N -m diffwam_exec.posehead.cli train ...      (data-parallel)
    python -m diffwam_exec.posehead.cli evaluate --records DIR --checkpoint NAME=RUN/final.pt ...
    python -m diffwam_exec.posehead.cli export-blocks --checkpoint RUN/final.pt --out blocks.safetensors
    python -m diffwam_exec.posehead.cli reproduce --out DIR [--write-docs]   (5 seeds, intervals, a control)

``main(argv)`` returns the exit status; bad arguments or input print one line and give 2.
The paper's ablation axes are options: ``--taps`` (DiT blocks, e.g. 3,5,7 / 23,25,27 / 33,35,37 /
15,25,35), ``--evaluations`` (retained backbone evaluations 1-4, K = {0..n-1}), ``--train-records``
(nested training-set size), and the loss recipe ``--rotation-weight``, ``--rho``,
``--huber-delta``, ``--no-depth-normalisation``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from diffwam_exec.errors import CoreError

VARIANTS = ("flash", "diffwam")
SIZES = ("reduced", "full")


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError("expected at least one integer")
    return values


def _blocks(text: str) -> tuple[str, ...]:
    from diffwam_exec.posehead.config import BLOCKS

    if text.strip() == "none":
        return ()
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    unknown = [n for n in names if n not in BLOCKS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"expected blocks among {','.join(BLOCKS)} (or 'none'), got {text!r}")
    return names


def _pair(text: str) -> tuple[int, int]:
    values = _ints(text.replace("x", ","))
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"expected HxW, got {text!r}")
    return values  # type: ignore[return-value]


def _named(text: str) -> tuple[str, str]:
    if "=" in text:
        name, value = text.split("=", 1)
        return name, value
    return Path(text).parent.name or text, text


def head_config(variant: str, size: str, taps: tuple[int, ...] | None = None, evaluations: int | None = None,
                states: tuple[int, ...] | None = None, **overrides: object):
    """The PoseHeadConfig a command line names: variant, size, ablation axes, reduced sizes."""
    from diffwam_exec.errors import InvalidArgumentError
    from diffwam_exec.posehead.config import PoseHeadConfig

    config = PoseHeadConfig.flash() if variant == "flash" else PoseHeadConfig.diffwam()
    changes: dict[str, object] = {k: v for k, v in overrides.items() if v is not None}
    if taps is not None:
        changes["dit_blocks"] = taps
    if evaluations is not None and states is not None:
        raise InvalidArgumentError("give --evaluations or --states, not both")
    if evaluations is not None:
        if not 1 <= evaluations <= 4:
            raise InvalidArgumentError(f"--evaluations must be 1..4, got {evaluations}")
        changes["schedule_indices"] = tuple(range(evaluations))
    if states is not None:
        changes["schedule_indices"] = states
    if size == "reduced":
        return config.reduced(**changes)
    from dataclasses import replace

    return replace(config, **changes)


def _add_head_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("head")
    group.add_argument("--variant", choices=VARIANTS, default="flash", help="DiffWAM-Flash (K={0}) or DiffWAM (K={0,1,2,3})")
    group.add_argument("--size", choices=SIZES, default="reduced", help="CPU-sized (default) or the paper's full size")
    group.add_argument("--taps", type=_ints, help="DiT blocks read, e.g. 15,25,35 (default)")
    group.add_argument("--evaluations", type=int, help="retained backbone evaluations 1-4 (K = 0..n-1)")
    group.add_argument("--states", type=_ints, help="retained schedule indices, e.g. 0,2")
    group.add_argument("--grid", type=_pair, help="feature grid HxW (reduced default 3x4)")
    group.add_argument("--geometry-grid", type=_pair, help="geometry grid HxW (reduced default 2x3)")
    group.add_argument("--channels", type=int, help="backbone channels C (reduced default 24)")
    group.add_argument("--d-model", type=int, help="width d (reduced default 32)")


def _head_from(args: argparse.Namespace):
    return head_config(args.variant, args.size, args.taps, args.evaluations, args.states,
                       feature_grid_hw=args.grid, geometry_grid_hw=args.geometry_grid,
                       backbone_channels=args.channels, d_model=args.d_model)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="diffwam-exec posehead", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)

    generate = commands.add_parser("generate", help="write synthetic record shards")
    generate.add_argument("--out", required=True, type=Path)
    generate.add_argument("--scenes", type=int, default=100)
    generate.add_argument("--records-per-scene", type=int, default=20)
    generate.add_argument("--first-scene", type=int, default=0)
    generate.add_argument("--records-per-shard", type=int, default=256)
    generate.add_argument("--feature-dtype", choices=("float32", "float16", "bfloat16"), default="float16")
    generate.add_argument("--seed", type=int, default=0, help="the synthetic backbone's seed")
    generate.add_argument("--noise-std", type=float)
    generate.add_argument("--distractors", type=int)
    generate.add_argument("--validation-fraction", type=float, default=0.1, help="scenes for model selection")
    generate.add_argument("--test-fraction", type=float, default=0.2, help="scenes for evaluate only")
    _add_head_options(generate)
    generate.set_defaults(run=_generate)

    train = commands.add_parser("train", help="train a readout (S1 or S2)")
    train.add_argument("--records", required=True, type=Path)
    train.add_argument("--out", required=True, type=Path)
    train.add_argument("--model", choices=("posehead", "mlp", "mean"), default="posehead",
                       help="the head, the MLP readout, or the mean-trajectory baseline (fitted)")
    train.add_argument("--stage", choices=("S1", "S2"), default="S1")
    train.add_argument("--init", help="S2: the S1 checkpoint to start from")
    train.add_argument("--load-blocks", action="append", default=[], metavar="FILE",
                       help="a safetensors file of prepared blocks (e.g. front_end, factorized), loaded after "
                            "the initialisation; repeatable (docs/POSEHEAD.md, 'Loading prepared blocks')")
    train.add_argument("--blocks-names", choices=("module", "provider"),
                       help="the naming of --load-blocks files (default: each file's metadata)")
    train.add_argument("--allow-partial-load", action="store_true",
                       help="let a --load-blocks file cover part of a block (the rest keeps its initial values)")
    train.add_argument("--freeze", type=_blocks, metavar="BLOCKS",
                       help="the blocks held fixed, comma-separated, or 'none' (default: front_end,factorized)")
    train.add_argument("--unfreeze", type=_blocks, metavar="BLOCKS",
                       help="train these blocks too, e.g. front_end,factorized for an S1 without prepared weights")
    train.add_argument("--resume", help="a checkpoint of this run to continue, or 'auto' (OUT/last.pt if any)")
    train.add_argument("--steps", type=int, default=20_000)
    train.add_argument("--batch-size", type=int, default=32, help="global batch")
    train.add_argument("--lr", type=float, default=1e-4, help="peak learning rate (paper: 1e-4)")
    train.add_argument("--warmup", type=int, default=1_000)
    train.add_argument("--min-lr-ratio", type=float, default=0.0)
    train.add_argument("--weight-decay", type=float, default=0.05)
    train.add_argument("--clip", type=float, default=1.0, help="gradient-norm clip")
    train.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto")
    train.add_argument("--device", default="auto")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--validation-fraction", type=float,
                       help="scenes for model selection (default: the records' split.json, else 0.1)")
    train.add_argument("--test-fraction", type=float,
                       help="scenes never trained or selected on (default: the records' split.json, else 0.2)")
    train.add_argument("--train-records", type=int, help="nested training-set size (tab:scaling)")
    train.add_argument("--rotation-weight", type=float, default=0.03, help="lambda_R")
    train.add_argument("--rho", choices=("huber", "l2", "l1"), default="huber")
    train.add_argument("--huber-delta", type=float, default=0.1)
    train.add_argument("--no-depth-normalisation", action="store_true", help="position residuals in metres, not / s0")
    train.add_argument("--checkpoint-every", type=int, default=1_000)
    train.add_argument("--eval-every", type=int, default=0)
    train.add_argument("--log-every", type=int, default=10)
    train.add_argument("--workers", type=int, default=0, help="DataLoader worker processes")
    train.add_argument("--threads", type=int, help="torch CPU threads")
    train.add_argument("--no-progress", action="store_true")
    _add_head_options(train)
    train.set_defaults(run=_train)

    export = commands.add_parser("export-blocks", help="write blocks of a checkpoint to a safetensors file")
    export.add_argument("--checkpoint", required=True, type=Path)
    export.add_argument("--out", required=True, type=Path)
    export.add_argument("--blocks", type=_blocks, help="comma-separated (default: all)")
    export.add_argument("--names", choices=("module", "provider"), default="module",
                        help="the tensors' names: ours, or the feature provider's (front_end, factorized)")
    export.set_defaults(run=_export_blocks)

    again = commands.add_parser("reproduce", help="the head against its baselines: seeds, 95 % intervals, a control task")
    again.add_argument("--out", required=True, type=Path, help="records, runs and results.json (a rerun continues)")
    again.add_argument("--seeds", type=_ints, help="default 0,1,2,3,4")
    again.add_argument("--scenes", type=int)
    again.add_argument("--records-per-scene", type=int)
    again.add_argument("--steps", type=int)
    again.add_argument("--batch-size", type=int)
    again.add_argument("--lr", type=float, help="peak learning rate (default: the paper's 1e-4)")
    again.add_argument("--ablation-lr", help="head and MLP also at this rate (default 1e-3; 'none': no ablation)")
    again.add_argument("--workers", type=int, help="training processes at once, one thread each (default 2)")
    again.add_argument("--device", help="default cpu (cuda with --full)")
    again.add_argument("--full", action="store_true", help="the paper's schedule on 400 scenes, for a GPU")
    again.add_argument("--write-docs", action="store_true", help="the table into docs/POSEHEAD.md, the figure into docs/figures")
    again.set_defaults(run=_reproduce)

    evaluate = commands.add_parser("evaluate", help="tables (and figures) on held-out records")
    evaluate.add_argument("--records", required=True, type=Path)
    evaluate.add_argument("--checkpoint", action="append", type=_named, default=[], metavar="[NAME=]PATH")
    evaluate.add_argument("--split", choices=("test", "validation", "train", "all"), default="test",
                          help="which scenes, by the split each checkpoint was trained with (default: test)")
    evaluate.add_argument("--by-family", action="store_true", help="also a per-family table for each model")
    evaluate.add_argument("--markdown", action="store_true")
    evaluate.add_argument("--figures", type=Path, help="folder for trajectories.png (and curves.png)")
    evaluate.add_argument("--curves", action="append", type=_named, default=[], metavar="[NAME=]metrics.jsonl")
    evaluate.add_argument("--samples", type=int, default=6, help="records shown in trajectories.png")
    evaluate.add_argument("--json", type=Path, help="write the metrics as JSON")
    evaluate.add_argument("--batch-size", type=int, default=32)
    evaluate.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="fp32")
    evaluate.add_argument("--device", default="cpu")
    evaluate.set_defaults(run=_evaluate)
    return parser


def _generate(args: argparse.Namespace) -> int:
    from diffwam_exec.posehead.records import RecordStore, write_shards
    from diffwam_exec.posehead.splits import SplitSpec, write_split_manifest
    from diffwam_exec.posehead.synthetic_records import SyntheticRecordConfig, SyntheticRecordGenerator

    head = _head_from(args)
    overrides = {k: v for k, v in (("noise_std", args.noise_std), ("distractors", args.distractors)) if v is not None}
    generator = SyntheticRecordGenerator(SyntheticRecordConfig.for_head(head, seed=args.seed, **overrides))
    spec = SplitSpec(args.validation_fraction, args.test_fraction)  # checked before anything is written
    paths = write_shards(args.out, generator.records(args.scenes, args.records_per_scene, args.first_scene),
                         args.records_per_shard, args.feature_dtype)
    manifest = write_split_manifest(RecordStore(args.out), spec)
    print(f"wrote {args.scenes * args.records_per_scene} records in {len(paths)} shards to {args.out}; split: {manifest}")
    return 0


def _train(args: argparse.Namespace) -> int:
    import torch

    from diffwam_exec.posehead.config import LossConfig
    from diffwam_exec.posehead.train import TrainConfig, fit_mean_baseline, latest_checkpoint, train

    if args.threads:
        torch.set_num_threads(args.threads)
    head = _head_from(args)
    if args.freeze is not None or args.unfreeze is not None:
        from dataclasses import replace

        if args.freeze is not None and args.unfreeze is not None:
            from diffwam_exec.errors import InvalidArgumentError

            raise InvalidArgumentError("give --freeze or --unfreeze, not both")
        frozen = args.freeze if args.freeze is not None else tuple(b for b in head.frozen_blocks if b not in args.unfreeze)
        head = replace(head, frozen_blocks=frozen)
    if args.model == "mean":
        from diffwam_exec.posehead.records import RecordStore
        from diffwam_exec.posehead.splits import split_spec_for

        spec = split_spec_for(RecordStore(args.records), args.validation_fraction, args.test_fraction)
        path = fit_mean_baseline(args.records, head, args.out / "final.pt", spec, args.train_records, args.seed)
        print(f"mean trajectory fitted: {path}")
        return 0
    loss = LossConfig(rotation_weight=args.rotation_weight, huber_delta=args.huber_delta, rho=args.rho,
                      depth_normalised=not args.no_depth_normalisation)
    config = TrainConfig(
        stage=args.stage, model_kind=args.model, steps=args.steps, batch_size=args.batch_size, peak_lr=args.lr,
        warmup_steps=args.warmup, min_lr_ratio=args.min_lr_ratio, weight_decay=args.weight_decay,
        grad_clip_norm=args.clip, precision=args.precision, device=args.device, seed=args.seed,
        validation_fraction=args.validation_fraction, test_fraction=args.test_fraction,
        train_records=args.train_records, loss=loss, init_from=args.init,
        load_blocks=tuple(args.load_blocks), load_blocks_names=args.blocks_names, allow_partial_load=args.allow_partial_load,
        checkpoint_every=args.checkpoint_every, eval_every=args.eval_every, log_every=args.log_every,
        num_workers=args.workers, progress=not args.no_progress)
    resume = args.resume
    if resume == "auto":
        resume = latest_checkpoint(args.out)
    result = train(args.records, args.out, head, config, resume=resume)
    if result.validation is not None:
        summary = {k: v for k, v in result.validation.items() if k != "by_family"}
        print(f"{result.steps} steps; validation: {json.dumps(summary)}; checkpoint {result.final_checkpoint}")
    return 0


def _export_blocks(args: argparse.Namespace) -> int:
    from diffwam_exec.errors import InvalidArgumentError
    from diffwam_exec.posehead.checkpoints import load_model
    from diffwam_exec.posehead.weights import file_sha256, save_blocks

    model, kind, _ = load_model(args.checkpoint)
    if kind != "posehead":
        raise InvalidArgumentError(f"{args.checkpoint}: a {kind} checkpoint has no blocks")
    path = save_blocks(model, args.out, args.blocks, args.names)
    print(f"wrote {path} (sha256 {file_sha256(path)})")
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    import time

    from diffwam_exec.posehead.reproduce import ReproduceConfig, reproduce, table, write_docs

    overrides = {name: value for name, value in (
        ("seeds", args.seeds), ("scenes", args.scenes), ("records_per_scene", args.records_per_scene),
        ("steps", args.steps), ("batch_size", args.batch_size), ("peak_lr", args.lr), ("workers", args.workers), ("device", args.device)) if value is not None}
    if args.ablation_lr is not None:
        overrides["ablation_lr"] = None if args.ablation_lr == "none" else float(args.ablation_lr)
    config = ReproduceConfig.full(**overrides) if args.full else ReproduceConfig(**overrides)
    started = time.perf_counter()
    rows = reproduce(config, args.out, log=lambda line: print(line, flush=True))
    seconds = time.perf_counter() - started
    print(f"\n{table(rows)}\n\n{len(rows)} runs in {seconds / 60:.1f} min; results: {args.out / 'results.json'}")
    if args.write_docs:
        command = "diffwam-exec posehead reproduce --out RUN" + (" --full" if args.full else "") + " --write-docs"
        print("wrote " + ", ".join(str(p) for p in write_docs(rows, config, seconds, command)))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from diffwam_exec.errors import InvalidArgumentError
    from diffwam_exec.posehead.evaluate import evaluate_checkpoint, format_by_family, format_comparison
    from diffwam_exec.posehead.figures import pick_samples, training_curves, trajectory_views
    from diffwam_exec.posehead.records import RecordStore

    if not args.checkpoint:
        raise InvalidArgumentError("evaluate needs at least one --checkpoint")
    store = RecordStore(args.records)
    results = {}
    evaluated: list[int] | None = None
    for name, path in args.checkpoint:
        # Each checkpoint's own split: never a scene it trained on, whatever the records' manifest says.
        indices, results[name] = evaluate_checkpoint(path, store, args.split, device=args.device,
                                                     precision=args.precision, batch_size=args.batch_size)
        if evaluated is not None and indices != evaluated:
            raise InvalidArgumentError(f"{path}: was trained with another split than {args.checkpoint[0][1]}: "
                                       "their test sets differ, so their scores would not compare")
        evaluated = indices
    episodes = len(next(iter(results.values())).predictions)
    print(f"{args.split} records: {episodes} (split by scene id)\n")
    print(format_comparison(results, markdown=args.markdown))
    if args.by_family:
        for name, result in results.items():
            print(f"\n{name} by task family\n")
            print(format_by_family(result, markdown=args.markdown))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({name: r.as_json() for name, r in results.items()}, indent=2))
    if args.figures:
        first = next(iter(results.values()))
        samples = pick_samples(first.predictions, args.samples)
        written = [trajectory_views(samples, {n: r.predictions for n, r in results.items()}, args.figures / "trajectories.png")]
        if args.curves:
            written.append(training_curves(dict(args.curves), args.figures / "curves.png"))
        print("\nfigures: " + ", ".join(str(p) for p in written))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (CoreError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
