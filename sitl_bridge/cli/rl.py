"""``sitl-bridge train``: training gain policies (``evaluate`` lives in :mod:`sitl_bridge.cli.evaluate`)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from sitl_bridge.errors import UsageError

log = logging.getLogger(__name__)


def cmd_train(args: argparse.Namespace) -> int:
    """Train a policy and write its folder; prints the evaluation table."""
    from sitl_bridge.paths import policies_dir
    from sitl_bridge.rl.train import TrainConfigError, format_table, load_train_config, train

    try:
        cfg = load_train_config(args.config, timesteps=args.timesteps, seed=args.seed, algo=args.algo)
    except TrainConfigError as exc:
        raise UsageError(str(exc)) from None
    if args.no_progress:
        import dataclasses

        cfg = dataclasses.replace(cfg, progress_bar=False)
    out = Path(args.out) if args.out else policies_dir() / f"{cfg.algo}-adrc-s{cfg.seed}"
    card = train(cfg, out)
    print(format_table(card["evaluation"]))
    print(f"wrote {out} ({card['wall_time_s']:.0f} s wall, {card['timesteps']} steps)")
    return 0


def register(sub) -> None:
    """Register ``train`` on the top-level subparsers."""
    t = sub.add_parser("train", help="train a DDPG/TD3 gain policy for the ADRC (writes policies/NAME)")
    t.add_argument("--config", default=None,
                   help="TOML training configuration (unknown keys rejected; paths in it are relative to it)")  # fmt: skip
    t.add_argument("--timesteps", type=int, default=None, help="agent steps (default from the config: 30000)")
    t.add_argument("--seed", type=int, default=None,
                   help="seed of the agent, the environment and the evaluation (default from the config: 0)")  # fmt: skip
    t.add_argument("--algo", choices=("ddpg", "td3"), default=None,
                   help="SB3 algorithm: ddpg or td3 (default from the config: ddpg)")  # fmt: skip
    t.add_argument("--out", default=None, help="policy folder (default policies/<algo>-adrc-s<seed>)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)
