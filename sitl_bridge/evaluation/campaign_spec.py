"""A campaign file: TOML of seeded distributions -> :class:`CampaignSpec`, and each run's draws.

A campaign file gives the number of runs, a seed, the base scenario (its [sim] and
[controller] tables are kept; payload, disturbances, wind and commands are drawn), the
controllers to compare (keys of :mod:`.controllers`), the reference of the paired
differences, and distributions::

    name = "robustness"
    runs = 200
    seed = 1
    base = "paper-step"
    duration_s = 4.0
    controllers = ["ddpg-adrc", "adrc-b12", "adrc-best", "mpc-b12", "pid"]
    reference = "adrc-b12"
    [adrc_best]            # gains of "adrc-best" (from `sitl-bridge evaluate`)
    b = 15.0
    wc = 45.0
    [adrc_rbest]           # gains of "adrc-rbest" (the realistic world's, `sitl-bridge headroom`)
    b = 14.0
    wc = 16.0
    [payload]              # k_m, k_J, CG offset (each component, m, FRD)
    mass_scale = { uniform = [0.7, 1.6] }
    inertia_scale = { uniform = [0.7, 1.6] }
    cg_offset_m = { uniform = [-0.01, 0.01] }
    [gust]                 # one body-torque window per run (N m, s)
    torque_nm = { uniform = [0.0, 0.75] }
    sign = { choice = [-1.0, 1.0] }
    axis = { choice = ["roll", "pitch", "yaw"] }
    shape = { choice = ["step", "one-minus-cosine"] }
    start_s = { uniform = [0.5, 2.5] }
    length_s = { uniform = [0.2, 1.0] }
    [wind]
    speed_m_s = { uniform = [0.0, 8.0] }
    from_deg = { uniform = [0.0, 360.0] }
    turbulence = { choice = ["none", "light", "moderate"] }
    [command]              # one axis gets a profile; the other two hold 0 deg
    axis = { choice = ["roll", "pitch"] }
    kind = { choice = ["steps", "sweep"], weights = [0.7, 0.3] }
    step_deg = { uniform = [-15.0, 15.0] }
    second_step_deg = { uniform = [-15.0, 15.0] }
    second_step_s = { uniform = [1.0, 3.0] }
    sweep_amplitude_deg = { uniform = [5.0, 10.0] }
    sweep_f0_hz = { uniform = [0.05, 0.3] }
    sweep_f1_hz = { uniform = [0.5, 1.5] }

A distribution is a constant (number or string), ``{uniform = [lo, hi]}`` or
``{choice = [...], weights = [...]}``. Every parameter takes exactly one uniform draw (three
for ``cg_offset_m`` and ``payload_offset_m``) from the run's own generator, ``SeedSequence(seed, spawn_key=(run,))``,
in a fixed order, whether it is used or not: run K is the same whatever ``--runs`` and
whatever the other distributions' kinds, and a campaign of N runs is the first N of a
longer one. Angles are in degrees in the file and in runs.csv (the scenario file's units).

The file is read and checked by :mod:`sitl_bridge.schema` (the same messages as scenario and
training files); what runs are made of the draws is :mod:`.campaign`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sitl_bridge.config import ScenarioError, resolve_scenario_path
from sitl_bridge.errors import UsageError
from sitl_bridge.evaluation.controllers import BEST_KEY, RBEST_KEY, ControllerChoice, parse_controller
from sitl_bridge.schema import SchemaError, Table, check_shape, is_number, read_toml, short

AXES = ("roll", "pitch", "yaw")
MAX_RUNS = 100_000
MAX_SPEC_BYTES = 1 << 20


class CampaignError(UsageError, SchemaError):
    """A campaign file is malformed: one line naming the file and the key (exit 2)."""


@dataclass(frozen=True)
class Dist:
    """A distribution of one parameter: constant, uniform [lo, hi] or weighted choice.

    Each :meth:`sample` consumes exactly one uniform draw of the generator.
    """

    kind: str
    lo: float = 0.0
    hi: float = 0.0
    options: tuple = ()
    cumulative: tuple[float, ...] = ()
    value: Any = None

    def sample(self, rng: np.random.Generator) -> Any:
        """One value (a float, or an option of a choice)."""
        u = float(rng.random())
        if self.kind == "constant":
            return self.value
        if self.kind == "uniform":
            return self.lo + (self.hi - self.lo) * u
        for opt, c in zip(self.options, self.cumulative):
            if u < c:
                return opt
        return self.options[-1]

    def values(self) -> tuple:
        """Every value a choice or constant can take (empty for uniform)."""
        return self.options if self.kind == "choice" else (() if self.kind == "uniform" else (self.value,))


_DIST_FORM = "a distribution is a constant, {uniform = [lo, hi]} or {choice = [...], weights = [...]}"


def parse_dist(table: Table, key: str, default: Any, lo_hi: tuple[float, float] | None = None, options: tuple = ()) -> Dist:
    """The distribution of ``table[key]``: numeric within ``lo_hi``, or one of ``options``."""
    v = table.raw(key, default)

    def check_value(x: Any) -> Any:
        if options:
            if isinstance(x, bool) or x not in options:
                raise table.err(key, f"{short(x, 40)} is not one of {', '.join(map(str, options))}")
            return x
        if not is_number(x):
            raise table.err(key, f"expected a finite number, got {short(x, 40)}")
        x = float(x)
        if lo_hi is not None and not (lo_hi[0] <= x <= lo_hi[1]):
            raise table.err(key, f"{x:g} is outside {lo_hi[0]:g}..{lo_hi[1]:g}")
        return x

    if not isinstance(v, dict):
        return Dist("constant", value=check_value(v))
    kinds = [k for k in v if k in ("uniform", "choice")]
    extra = [k for k in v if k not in ("uniform", "choice", "weights")]
    if len(kinds) != 1 or extra or ("weights" in v and kinds != ["choice"]):
        raise table.err(key, _DIST_FORM)
    if kinds[0] == "uniform":
        u = v["uniform"]
        if options:
            raise table.err(key, f"takes a constant or a choice of {', '.join(map(str, options))}, not uniform")
        if not (isinstance(u, list) and len(u) == 2):
            raise table.err(key, "uniform needs [lo, hi]")
        lo, hi = check_value(u[0]), check_value(u[1])
        if hi < lo:
            raise table.err(key, f"uniform [lo, hi] needs lo <= hi, got [{lo:g}, {hi:g}]")
        return Dist("uniform", lo, hi)
    opts = v["choice"]
    if not (isinstance(opts, list) and opts):
        raise table.err(key, "choice needs a non-empty list")
    opts = tuple(check_value(x) for x in opts)
    w = v.get("weights", [1.0] * len(opts))
    valid = isinstance(w, list) and len(w) == len(opts) and all(is_number(x) and x >= 0 for x in w)
    if not valid or not any(x > 0 for x in w):
        raise table.err(key, f"weights must be {len(opts)} non-negative numbers with a positive sum")
    wa = np.asarray(w, dtype=float)
    if not math.isfinite(sum(float(x) for x in w)):  # huge weights (1e308) overflow the sum: scale first
        wa = wa / wa.max()
    c = np.cumsum(wa) / float(wa.sum())
    return Dist("choice", options=opts, cumulative=tuple(float(x) for x in c))


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed campaign file (see the module docstring for the schema).

    Attributes
    ----------
    name, description : str
    source : str
        The file.
    runs : int
    seed : int
    base : str
        Base scenario (name or file).
    duration_s : float
        Duration of every run, s.
    controllers : tuple of str
        Controller keys.
    reference : str
        Reference controller of the paired differences.
    best : (b, w_c in rad/s) or None
        Gains of ``adrc-best``.
    policy : str or None
        Policy of ``ddpg-adrc`` (None: the shipped one).
    confidence : float
        Confidence level of the intervals.
    bootstrap : int
        Bootstrap resamples.
    dists : dict
        ``{section.key: Dist}`` in the sampling order.
    fingerprint : str
        SHA-256 of the file's content without ``runs`` (resume checks it), and of the twin's.
    twin : str or None
        Absolute path of the twin every run flies (``twin = "NAME.twin.json"``, relative to
        the campaign file, or ``campaign --twin``); the drawn payloads are payloads on it.
    rbest : (b, w_c in rad/s) or None
        Gains of ``adrc-rbest``.
    """

    name: str
    description: str
    source: str
    runs: int
    seed: int
    base: str
    duration_s: float
    controllers: tuple[str, ...]
    reference: str
    best: tuple[float, float] | None
    policy: str | None
    confidence: float
    bootstrap: int
    dists: dict = field(repr=False)
    fingerprint: str = ""
    twin: str | None = None
    rbest: tuple[float, float] | None = None

    def choices(self) -> dict[str, ControllerChoice]:
        """Controller key -> choice."""
        return {k: parse_controller(k, self.best, self.rbest) for k in self.controllers}


#: (section, key, default, numeric range or None, options) in sampling order.
_PARAMS: tuple[tuple[str, str, Any, tuple[float, float] | None, tuple], ...] = (
    ("payload", "mass_scale", 1.0, (0.2, 2.2), ()),
    ("payload", "inertia_scale", 1.0, (0.2, 5.0), ()),
    ("payload", "cg_offset_m", 0.0, (-0.2, 0.2), ()),
    ("gust", "torque_nm", 0.0, (0.0, 5.0), ()),
    ("gust", "sign", 1.0, (-1.0, 1.0), ()),
    ("gust", "axis", "pitch", None, AXES),
    ("gust", "shape", "step", None, ("step", "one-minus-cosine")),
    ("gust", "start_s", 1.0, (0.0, 3600.0), ()),
    ("gust", "length_s", 0.5, (1e-3, 3600.0), ()),
    ("wind", "speed_m_s", 0.0, (0.0, 40.0), ()),
    ("wind", "from_deg", 0.0, (-360.0, 360.0), ()),
    ("wind", "turbulence", "none", None, ("none", "light", "moderate", "severe")),
    ("command", "axis", "pitch", None, AXES),
    ("command", "kind", "steps", None, ("steps", "sweep")),
    ("command", "step_deg", 10.0, (-90.0, 90.0), ()),
    ("command", "second_step_deg", 8.0, (-90.0, 90.0), ()),
    ("command", "second_step_s", 2.0, (0.0, 3600.0), ()),
    ("command", "sweep_amplitude_deg", 10.0, (1e-3, 45.0), ()),
    ("command", "sweep_f0_hz", 0.1, (0.0, 100.0), ()),
    ("command", "sweep_f1_hz", 1.0, (0.0, 100.0), ()),
    # realism (issue 17), drawn after everything else so that older campaigns draw as before;
    # at the defaults a run has no [realism] table (the ideal vehicle)
    ("realism", "rotor_tau_up_ms", 0.0, (0.0, 200.0), ()),
    ("realism", "rotor_down_ratio", 2.0, (0.5, 5.0), ()),
    ("realism", "delay_steps", 0.0, (0.0, 100.0), ()),
    ("realism", "noise", "off", None, ("off", "on")),
    ("realism", "event", "none", None, ("none", "rotor_loss", "wind", "payload")),
    ("realism", "event_t_s", 2.5, (0.0, 3600.0), ()),
    ("realism", "rotor", 1, None, (1, 2, 3, 4)),
    ("realism", "rotor_loss_fraction", 0.2, (0.0, 1.0), ()),
    ("realism", "wind_front_m_s", 5.0, (0.0, 40.0), ()),
    # a payload of payload_kg picked up at event_t_s, or carried from the start and dropped then
    ("realism", "payload_action", "pick_up", None, ("pick_up", "drop")),
    ("realism", "payload_kg", 0.3, (0.0, 5.0), ()),
    ("realism", "payload_offset_m", 0.0, (-0.5, 0.5), ()),
)
#: Parameters drawn three times (one per FRD component, m).
_VECTORS = ("payload.cg_offset_m", "realism.payload_offset_m")
_TOP = ("name", "description", "runs", "seed", "base", "duration_s", "controllers", "reference", "policy",
        "confidence", "bootstrap", "adrc_best", "adrc_rbest", "payload", "gust", "wind", "command", "realism",
        "twin")  # fmt: skip


def load_campaign(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign file.

    Raises
    ------
    CampaignError
        Unreadable, not TOML, unknown key, bad type or value (the message names file and key).
    """
    src = str(path)
    return campaign_from_dict(read_toml(Path(path), src, CampaignError, "campaign file", MAX_SPEC_BYTES), src)


def campaign_from_dict(data: dict, src: str = "<memory>") -> CampaignSpec:
    """Validate a parsed campaign document (see :func:`load_campaign`)."""
    check_shape(data, src, CampaignError)
    top = Table(data, "", src, _TOP, CampaignError)
    name = top.get("name", str, check=lambda v: 0 < len(v) <= 40 and v.replace("-", "").replace("_", "").isalnum(),
                   msg="must be 1..40 letters, digits, '-' or '_'")  # fmt: skip
    runs = top.get("runs", int, check=lambda v: 1 <= v <= MAX_RUNS, msg=f"must be in 1..{MAX_RUNS}")
    seed = top.get("seed", int, 0, lambda v: 0 <= v < 2**63, "must be in 0..2^63-1")
    base = top.get("base", str, "paper-step")
    beside = Path(src).parent / base  # a path inside a file is relative to that file
    if src != "<memory>" and base.endswith(".toml") and not Path(base).is_absolute() and beside.is_file():
        base = str(beside.resolve())
    try:
        resolve_scenario_path(base)
    except ScenarioError as exc:
        raise top.err("base", str(exc)) from None
    duration = top.get("duration_s", float, 5.0, lambda v: 0.0 < v <= 600.0, "must be in (0, 600] s")
    ctrls = top.get("controllers", list, check=lambda v: 0 < len(v) <= 50, msg="needs 1..50 controller keys")
    if not all(isinstance(c, str) for c in ctrls) or len(set(ctrls)) != len(ctrls):
        raise top.err("controllers", "must be distinct strings")
    reference = top.get("reference", str, ctrls[0], lambda v: v in ctrls, "must be one of controllers")
    best = rbest = None
    if "adrc_best" in data:
        bs = top.table("adrc_best", ("b", "wc"))
        best = (bs.get("b", float, check=lambda v: 0.1 <= v <= 1000, msg="must be in 0.1..1000"),
                bs.get("wc", float, check=lambda v: 0.5 <= v <= 200, msg="must be in 0.5..200 rad/s"))  # fmt: skip
    if "adrc_rbest" in data:
        bs = top.table("adrc_rbest", ("b", "wc"))
        rbest = (bs.get("b", float, check=lambda v: 0.1 <= v <= 1000, msg="must be in 0.1..1000"),
                 bs.get("wc", float, check=lambda v: 0.5 <= v <= 200, msg="must be in 0.5..200 rad/s"))  # fmt: skip
    for c in ctrls:
        try:
            parse_controller(c, best, rbest)
        except UsageError as exc:
            hint = {BEST_KEY: " (give [adrc_best] b and wc)", RBEST_KEY: " (give [adrc_rbest] b and wc)"}.get(c, "")
            raise top.err("controllers", f"{exc}{hint}") from None
    sections = {s: top.table(s, tuple(k for sec, k, *_ in _PARAMS if sec == s))
                for s in ("payload", "gust", "wind", "command", "realism")}  # fmt: skip
    dists = {f"{s}.{k}": parse_dist(sections[s], k, d, r, o) for s, k, d, r, o in _PARAMS}
    sign = dists["gust.sign"]
    if sign.kind == "uniform" or not all(x in (-1.0, 1.0) for x in sign.values()):
        raise sections["gust"].err("sign", "must be 1, -1 or a choice of them")
    body = {k: v for k, v in data.items() if k != "runs"}
    fp = hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()
    twin = top.get("twin", str, None)
    spec = CampaignSpec(
        name=name,
        description=top.get("description", str, ""),
        source=src,
        runs=runs,
        seed=seed,
        base=base,
        duration_s=duration,
        controllers=tuple(ctrls),
        reference=reference,
        best=best,
        policy=top.get("policy", str, None),
        confidence=top.get("confidence", float, 0.95, lambda v: 0.5 <= v < 1.0, "must be in [0.5, 1)"),
        bootstrap=top.get("bootstrap", int, 2000, lambda v: 100 <= v <= 100_000, "must be in 100..100000"),
        dists=dists,
        fingerprint=fp,
        rbest=rbest,
    )
    if twin is None:
        return spec
    from sitl_bridge.twin import TwinError, resolve_twin_path

    try:
        return with_twin(spec, resolve_twin_path(twin, None if src == "<memory>" else src))
    except TwinError as exc:
        raise top.err("twin", str(exc)) from None


def with_twin(spec: CampaignSpec, path: str | Path) -> CampaignSpec:
    """``spec`` with every run flying the twin at ``path`` (checked now; its content is part of
    the fingerprint, so a resume never mixes two vehicles)."""
    import dataclasses

    from sitl_bridge.twin import load_twin

    p = Path(path).resolve()
    load_twin(p)
    digest = hashlib.sha256((spec.fingerprint + "\0").encode() + p.read_bytes()).hexdigest()
    return dataclasses.replace(spec, twin=str(p), fingerprint=digest)


def campaign_airframe(spec: CampaignSpec) -> str:
    """Which airframe the campaign's runs fly (before their drawn payloads), one line."""
    if spec.twin is None:
        return "the paper's 1.4 kg quadrotor (Table 1); payloads drawn on it"
    from sitl_bridge.twin import load_twin

    return load_twin(spec.twin).describe() + "; payloads drawn on it"


def sample_run(spec: CampaignSpec, run: int) -> dict:
    """The sampled parameters of run ``run`` (file units: deg, m, N m, s, m/s), and its seed."""
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed, spawn_key=(run,)))
    out: dict[str, Any] = {"run": run, "seed": int(rng.integers(0, 2**31))}
    for key, d in spec.dists.items():
        if key in _VECTORS:
            out[key] = [float(d.sample(rng)) for _ in range(3)]
        else:
            out[key] = d.sample(rng)
    return out
