"""``python -m pipeline train``: train TransFuser on a collected dataset."""

from __future__ import annotations

import argparse
import contextlib

from model.config import LEARNING_RATE, STANDING_KEEP, WEIGHT_DECAY
from pipeline.commands import finite_float, out_dir, seed


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "train", help="train TransFuser by imitation",
        description="Train TransFuser on a dataset written by `pipeline collect` (L1 waypoint "
        "loss, AdamW). Writes RUN/checkpoints/epoch_NNN.pt every epoch, RUN/last.pt for "
        "--resume, RUN/metrics.csv, RUN/loss.png and RUN/config.yaml. With --validate-every N "
        "the checkpoints of every N-th epoch drive --val-routes closed-loop and their driving "
        "score is recorded beside the loss.",
    )
    parser.add_argument("--data", required=True, help="training dataset directory")
    parser.add_argument("--val-data", help="offline validation dataset (loss per epoch)")
    parser.add_argument("--config", default="small",
                        help="model preset name (small, paper) or YAML path (default small)")
    parser.add_argument("--epochs", type=int, default=50, help="total epochs (default 50)")
    parser.add_argument("--out", required=True, type=out_dir, help="run directory RUN")
    parser.add_argument("--batch-size", type=int, default=16, help="default 16")
    parser.add_argument("--lr", type=finite_float, default=LEARNING_RATE,
                        help="default 1e-4 (paper)")
    parser.add_argument("--weight-decay", type=finite_float, default=WEIGHT_DECAY,
                        help="AdamW weight decay (default 0.01, paper)")
    parser.add_argument("--seed", type=seed, default=0, help="weights, shuffling and dropout")
    parser.add_argument("--standing-keep", type=finite_float, default=STANDING_KEEP, metavar="P",
                        help="share of the frames where the expert stands still (and stays "
                             f"for 2 s) that are trained on (default {STANDING_KEEP}; "
                             "1 = all, as the paper). Start-ups, still frames whose "
                             "waypoints move off, are always kept; the first line printed "
                             "counts both (in results/learned-agent a student stood at "
                             "green lights until the start-ups outnumbered the kept "
                             "standing frames)")
    parser.add_argument("--workers", type=int, default=1,
                        help="data loader processes (default 1: the next batches are read and "
                        "normalised on another core while this one trains, 7-9 %% faster on 2 "
                        "cores; 0 = in the training process). The batches, and so the run, are "
                        "the same for any number")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (default 1: on a busy shared CPU more threads "
                        "wait for each other; 0 = torch default, all cores). Runs are "
                        "bit-identical for the same thread count")
    parser.add_argument("--resume", action="store_true",
                        help="continue RUN from RUN/last.pt up to --epochs")
    parser.add_argument("--init", metavar="CHECKPOINT",
                        help="start from this checkpoint's weights instead of random ones "
                        "(fine-tuning, e.g. on a larger dataset): fresh optimizer, epochs "
                        "count from 1, the preset must match")
    parser.add_argument("--validate-every", type=int, default=0, metavar="N",
                        help="closed-loop validation every N epochs (0 = off)")
    parser.add_argument("--val-routes", help="route XML for closed-loop validation")
    parser.add_argument("--val-seeds", type=seed, nargs="+", default=[0],
                        help="simulation seeds of closed-loop validation (default 0; one "
                        "seed's DS swings by several points, so use 3 to rank checkpoints "
                        "that are close)")
    parser.add_argument("--val-workers", type=int, default=1,
                        help="evaluation processes for closed-loop validation")
    parser.add_argument("--val-batch", type=int, default=8, metavar="N",
                        help="routes each validation process drives side by side, the "
                        "network run once for all (default 8; the scores do not depend on it)")
    parser.add_argument("--val-town", help="override the town of the validation routes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> int:
    from model.distributed import env_rank
    from model.train import TrainConfig, train
    from pipeline.backends import cluster
    from pipeline.evaluation.validation import closed_loop_validator

    cfg = TrainConfig(
        data=args.data, out=str(args.out), preset=args.config, val_data=args.val_data,
        epochs=args.epochs, batch_size=args.batch_size, seed=args.seed, workers=args.workers,
        threads=args.threads,
        lr=args.lr, weight_decay=args.weight_decay, standing_keep=args.standing_keep,
        resume=args.resume, init=args.init,
        validate_every=args.validate_every, val_routes=args.val_routes,
        val_seeds=tuple(args.val_seeds), val_workers=args.val_workers, val_batch=args.val_batch,
        val_town=args.val_town,
        progress=not args.no_progress,
    )
    validate = closed_loop_validator(cfg) if cfg.validate_every else None
    # one pool of validation workers for the whole run: every validation after the first
    # finds them warm (imports, fork server, towns, idle route processes)
    with cluster("local", None, cfg.val_workers) if validate else contextlib.nullcontext():
        history = train(cfg, validate)
    if env_rank() != 0:
        return 0  # under torchrun rank 0 alone reports, as it alone writes the run
    last = history[-1]
    val = last["val_loss"]
    val_text = "no --val-data" if val != val else f"val L1 {val:.4f} m"  # nan: no val set
    print(f"trained {last['epoch']} epochs: train L1 {last['train_loss']:.4f} m, {val_text} "
          f"-> {args.out}")
    return 0
