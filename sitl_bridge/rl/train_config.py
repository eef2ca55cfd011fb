"""Training configuration files: TOML -> :class:`TrainConfig` (with its ``[env]`` table).

Read and checked by :mod:`sitl_bridge.schema`, like scenario and campaign files: one line
``FILE: KEY: WHAT`` for an unknown key (with a suggestion), a wrong type, NaN/inf, a number
too large, a value out of its range (:data:`RANGES`, :data:`ENV_RANGES`), or a value the
dataclass itself refuses.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from sitl_bridge.rl.env import OBSERVATIONS, REWARDS, TERMINATION_COSTS, EnvConfig
from sitl_bridge.schema import SchemaError, Table, check_shape, dataclass_from_table, read_toml

PAPER_SCENARIOS = ("paper-step", "paper-gust", "paper-sweep")
#: Largest training configuration file read, bytes.
MAX_CONFIG_BYTES = 1 << 20


class TrainConfigError(SchemaError):
    """A training configuration file is malformed (unknown key, wrong type, bad value)."""


@dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (TOML: top-level keys plus an ``[env]`` table of EnvConfig).

    Attributes
    ----------
    algo : str
        ``"ddpg"`` or ``"td3"``.
    timesteps : int
        Agent steps (each ``env.action_repeat`` control steps).
    seed : int
    net_arch : tuple of int
        Hidden layers of actor and critic.
    learning_rate, batch_size, buffer_size, gamma, tau, learning_starts, train_freq, gradient_steps
        SB3 off-policy parameters.
    noise : str
        ``"normal"`` or ``"ou"`` action noise.
    noise_sigma : float
        Noise standard deviation in the [-1, 1] action units.
    clip_obs : float
        VecNormalize observation clip.
    eval_every : int
        Agent steps between evaluations on ``eval_scenarios`` (0: only at the end).
    eval_scenarios : tuple of str
    select : str
        ``"best"`` (the evaluated actor with the lowest score) or ``"last"``.
    progress_bar : bool
    torch_threads : int
    runs_dir : str
        Tensorboard logs and checkpoints go to ``runs_dir/train-<name>/``.
    env : EnvConfig
    """

    algo: str = "ddpg"
    timesteps: int = 25_000
    seed: int = 0
    net_arch: tuple[int, ...] = (64, 64)
    learning_rate: float = 1e-3
    batch_size: int = 256
    buffer_size: int = 100_000
    gamma: float = 0.98
    tau: float = 0.005
    learning_starts: int = 1000
    train_freq: int = 1
    gradient_steps: int = 1
    noise: str = "normal"
    noise_sigma: float = 0.3
    clip_obs: float = 10.0
    eval_every: int = 5000
    eval_scenarios: tuple[str, ...] = PAPER_SCENARIOS
    select: str = "last"
    progress_bar: bool = True
    torch_threads: int = 1
    runs_dir: str = "runs"
    env: EnvConfig = field(default_factory=lambda: EnvConfig(reward_scale=0.01, r1_weight=50.0))

    def __post_init__(self) -> None:
        if self.algo not in ("ddpg", "td3"):
            raise TrainConfigError(f"algo must be 'ddpg' or 'td3', got {self.algo!r}")
        if self.noise not in ("normal", "ou"):
            raise TrainConfigError(f"noise must be 'normal' or 'ou', got {self.noise!r}")
        if self.select not in ("best", "last"):
            raise TrainConfigError(f"select must be 'best' or 'last', got {self.select!r}")
        if self.timesteps < 1 or self.batch_size < 1 or not self.net_arch:
            raise TrainConfigError("timesteps and batch_size must be >= 1 and net_arch non-empty")

    def as_dict(self) -> dict:
        """Plain dict for the policy card."""
        return dataclasses.asdict(self)


def _in(lo: float, hi: float):
    return lambda v: lo <= v <= hi


#: Ranges and choices of TrainConfig's fields: (predicate, message).
RANGES = {
    "algo": (lambda v: v in ("ddpg", "td3"), "must be 'ddpg' or 'td3'"),
    "noise": (lambda v: v in ("normal", "ou"), "must be 'normal' or 'ou'"),
    "select": (lambda v: v in ("best", "last"), "must be 'best' or 'last'"),
    "timesteps": (_in(1, 10**9), "must be in 1..1e9"),
    "seed": (_in(0, 2**32 - 1), "must be in 0..2^32-1"),
    "net_arch": (lambda v: 0 < len(v) <= 16 and all(isinstance(x, int) and 1 <= x <= 4096 for x in v),
                 "must be 1..16 layer widths in 1..4096"),
    "learning_rate": (lambda v: 0.0 < v <= 1.0, "must be in (0, 1]"),
    "batch_size": (_in(1, 1 << 20), "must be in 1..1048576"),
    "buffer_size": (_in(1, 10**8), "must be in 1..1e8"),
    "gamma": (_in(0.0, 1.0), "must be in 0..1"),
    "tau": (lambda v: 0.0 < v <= 1.0, "must be in (0, 1]"),
    "learning_starts": (_in(0, 10**9), "must be in 0..1e9"),
    "train_freq": (_in(1, 10**6), "must be in 1..1e6"),
    "gradient_steps": (lambda v: v == -1 or 1 <= v <= 10**6, "must be -1 or in 1..1e6"),
    "noise_sigma": (_in(0.0, 10.0), "must be in 0..10"),
    "clip_obs": (lambda v: 0.0 < v <= 1e6, "must be in (0, 1e6]"),
    "eval_every": (_in(0, 10**9), "must be in 0..1e9"),
    "torch_threads": (_in(1, 256), "must be in 1..256"),
}  # fmt: skip
#: Ranges and choices of the ``[env]`` table's fields (EnvConfig checks its own consistency too).
ENV_RANGES = {
    "axis": (lambda v: v in (-1, 0, 1), "must be 0 (roll), 1 (pitch) or -1 (either, per episode)"),
    "observation": (lambda v: v in OBSERVATIONS, f"must be one of {', '.join(OBSERVATIONS)}"),
    "reward": (lambda v: v in REWARDS, f"must be one of {', '.join(REWARDS)}"),
    "episode_s": (lambda v: 0.0 < v <= 3600.0, "must be in (0, 3600] s"),
    "action_repeat": (_in(1, 10_000), "must be in 1..10000"),
    "reward_scale": (lambda v: 0.0 < v <= 1e6, "must be in (0, 1e6]"),
    "r1_weight": (_in(0.0, 1e6), "must be in 0..1e6"),
    "termination_deg": (lambda v: 0.0 < v <= 180.0, "must be in (0, 180] deg"),
    "sweep_probability": (_in(0.0, 1.0), "must be in 0..1"),
    "gust_probability": (_in(0.0, 1.0), "must be in 0..1"),
    "effort_weight": (_in(0.0, 1e6), "must be in 0..1e6 (reward per N/s of |du/dt| a control step)"),
    "gain_change_weight": (_in(0.0, 1e6), "must be in 0..1e6 (reward per unit of action change a decision)"),
    "campaign_seed": (_in(-1, 2**32 - 1), "must be -1 (the campaign's own) or in 0..2^32-1"),
    "mix_probability": (_in(0.0, 1.0), "must be in 0..1"),
    "termination_cost": (lambda v: v in TERMINATION_COSTS, f"must be one of {', '.join(TERMINATION_COSTS)}"),
}


def train_config_from_dict(data: dict, src: str = "<memory>") -> TrainConfig:
    """Validate a parsed training configuration (see :func:`load_train_config`)."""
    check_shape(data, src, TrainConfigError)
    defaults = TrainConfig()
    table = Table(data, "", src, tuple(f.name for f in dataclasses.fields(defaults)), TrainConfigError)
    return dataclass_from_table(defaults, table, RANGES, {"env": ENV_RANGES})


def _paths_relative_to(cfg: TrainConfig, path: Path) -> TrainConfig:
    """``[env] campaign`` and ``twin`` of the file at ``path``, relative to that file's folder (as absolute paths).

    A value that names no file there keeps its old lookup (the working directory, then the
    shipped ``scenarios/``), so older configs that wrote paths from the checkout root still load.
    """
    env = cfg.env
    for key in ("campaign", "mix_campaign", "twin"):
        value = getattr(env, key)
        if not value or Path(value).is_absolute():
            continue
        beside = (path.parent / value).resolve()
        if beside.is_file():
            env = dataclasses.replace(env, **{key: str(beside)})
    return cfg if env is cfg.env else dataclasses.replace(cfg, env=env)


def load_train_config(path: str | Path | None, **overrides) -> TrainConfig:
    """TrainConfig from a TOML file (None: defaults), then keyword overrides (None ignored)."""
    cfg = TrainConfig()
    if path is not None:
        src = str(path)
        cfg = train_config_from_dict(
            read_toml(Path(path), src, TrainConfigError, "training configuration", MAX_CONFIG_BYTES), src
        )
        cfg = _paths_relative_to(cfg, Path(path))
    kw = {k: v for k, v in overrides.items() if v is not None}
    try:
        return dataclasses.replace(cfg, **kw) if kw else cfg
    except ValueError as exc:
        raise TrainConfigError(str(exc)) from None
