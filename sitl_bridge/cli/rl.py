"""``sitl-bridge train`` and ``card``: training gain policies and regenerating their cards' claim
(``evaluate`` lives in :mod:`sitl_bridge.cli.evaluate`)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from sitl_bridge.cli import options
from sitl_bridge.errors import UsageError

log = logging.getLogger(__name__)


def cmd_train(args: argparse.Namespace) -> int:
    """Train a policy and write its folder; prints the evaluation table."""
    from sitl_bridge.paths import policies_dir
    from sitl_bridge.rl.train import format_table, train
    from sitl_bridge.rl.train_config import TrainConfigError, load_train_config

    try:
        cfg = load_train_config(args.config, timesteps=args.timesteps, seed=args.seed, algo=args.algo)
    except TrainConfigError as exc:
        raise UsageError(str(exc)) from None
    import dataclasses

    if args.no_progress:
        cfg = dataclasses.replace(cfg, progress_bar=False)
    if args.twin:
        from sitl_bridge.twin import load_twin

        load_twin(args.twin)  # a bad twin is one line before training starts
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, twin=str(Path(args.twin).resolve())))
    out = Path(args.out) if args.out else policies_dir() / f"{cfg.algo}-adrc-s{cfg.seed}"
    card = train(cfg, out)
    print(format_table(card["evaluation"]))
    print(f"wrote {out} ({card['wall_time_s']:.0f} s wall, {card['timesteps']} steps)")
    return 0


def cmd_card(args: argparse.Namespace) -> int:
    """Fly the card's campaign claim again (policy against the best constant) and write it.

    Defaults come from the policy card's own ``campaign_claim`` (campaign, best constant,
    slice size); the full campaign's ``runs`` unless ``--runs``. With ``--check`` the figures
    are compared with the card's (exit 1 on a difference).
    """
    from sitl_bridge.evaluation.campaign import load_campaign
    from sitl_bridge.output import check_writable, json_safe
    from sitl_bridge.paths import scenarios_dir
    from sitl_bridge.policy import load_policy
    from sitl_bridge.rl.claim import SLICE_RUNS, card_claim, compare_claims

    pdir, _actor, card = load_policy(args.policy)
    stated = card.get("campaign_claim", {})
    campaign = args.campaign or stated.get("campaign", "campaigns/robustness.toml")
    path = Path(campaign)
    if not path.is_file() and (scenarios_dir() / path).is_file():
        path = scenarios_dir() / path
    spec = load_campaign(path)
    best = tuple(args.best) if args.best else tuple(stated.get("best", ()) or (spec.best or ()))
    if len(best) != 2:
        raise UsageError(f"{path}: no best constant: give --best B WC (or [adrc_best] in the campaign)")
    runs = spec.runs if args.runs is None else args.runs
    if args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    slice_runs = args.slice if args.slice is not None else min(runs, stated.get("slice", {}).get("runs", SLICE_RUNS))
    if not 1 <= runs <= 100_000 or not 0 <= slice_runs <= runs:
        raise UsageError(f"--runs must be in 1..100000 and --slice in 0..runs, got {runs} and {slice_runs}")
    if args.check and not stated:
        raise UsageError(f"{pdir}: the card states no campaign_claim to check")
    if args.check and runs != stated.get("test", {}).get("runs"):
        raise UsageError(f"--check needs the card's {stated.get('test', {}).get('runs')} runs, got --runs {runs}")
    if args.out and Path(args.out).is_dir():
        raise UsageError(f"--out {args.out}: is a folder (give a file name, e.g. claim.json)")
    out = check_writable(Path(args.out).parent) if args.out else None
    claim = card_claim(path, pdir, best, runs, slice_runs, args.jobs)
    claim["campaign"] = campaign
    test = claim["test"]
    for m in ("itae", "itse", "iae"):
        r = test[m]
        print(f"{m.upper()}: median change {100 * r['change']:+.1f} % [{100 * r['ci_low']:+.1f}, {100 * r['ci_high']:+.1f}], "
              f"median per-run ratio {r['median_ratio']:.4f}")  # fmt: skip
    print(f"diverged: policy {test['diverged_policy']}, best {test['diverged_best']}; beats on the campaign: {test['beats']}, "
          f"on the paper scenarios: {claim['paper_beats']}, overall: {claim['beats_best_constant']}")  # fmt: skip
    if out is not None:
        Path(args.out).write_text(json.dumps(json_safe(claim), indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.out}")
    if args.check:
        diffs = compare_claims(claim, stated)
        for line in diffs[:20]:
            print(f"differs: {line}")
        print(f"card {pdir / 'card.json'}: {'every figure reproduced' if not diffs else f'{len(diffs)} figures differ'}")
        return 1 if diffs else 0
    return 0


def _grid_search_args(args: argparse.Namespace):
    """The campaign, runs and grid of ``best-constant`` and ``headroom`` (one-line errors)."""
    from sitl_bridge.evaluation.campaign import load_campaign
    from sitl_bridge.evaluation.search import GridSpec
    from sitl_bridge.paths import scenarios_dir

    path = Path(args.campaign)
    if not path.is_file() and (scenarios_dir() / path).is_file():
        path = scenarios_dir() / path
    spec = load_campaign(path)
    runs = spec.runs if args.runs is None else args.runs
    if not 1 <= runs <= spec.runs:
        raise UsageError(f"--runs must be in 1..{spec.runs} (the campaign's runs), got {runs}")
    n_b, n_wc = args.grid
    if not (1 <= n_b <= 50 and 1 <= n_wc <= 50):
        raise UsageError(f"--grid must be two counts in 1..50, got {n_b} {n_wc}")
    for flag, (lo, hi) in (("--b-bounds", args.b_bounds), ("--wc-bounds", args.wc_bounds)):
        if not (0.0 < lo <= hi < 1e4):
            raise UsageError(f"{flag} must satisfy 0 < low <= high, got {lo:g} {hi:g}")
    return spec, runs, GridSpec(tuple(args.b_bounds), tuple(args.wc_bounds), n_b, n_wc, not args.no_refine)


def cmd_best_constant(args: argparse.Namespace) -> int:
    """Grid search of the best constant ADRC (b, w_c) on the first runs of a (validation) campaign."""
    from sitl_bridge.evaluation.campaign_search import search_on_campaign
    from sitl_bridge.evaluation.executors import make_executor
    from sitl_bridge.output import check_writable, json_safe

    spec, runs, grid = _grid_search_args(args)
    if args.out and Path(args.out).is_dir():
        raise UsageError(f"--out {args.out}: is a folder (give a file name, e.g. search.json)")
    if args.out:
        check_writable(Path(args.out).parent)
    executor = make_executor("local", args.jobs)
    try:
        res = search_on_campaign(spec, grid, runs, executor)
    finally:
        executor.close()
    print(f"best constant on the first {runs} runs of {spec.name} (seed {spec.seed}): b = {res['best'][0]:g}, "
          f"w_c = {res['best'][1]:g} rad/s (score {res['score']:.5f}: mean log(ITAE, ITSE, IAE))")  # fmt: skip
    for p in res["points"][: args.top]:
        print(f"  b {p['b']:6.3g}  w_c {p['wc']:6.3g}  score {p['score']:.5f}  median ITAE {p['median_itae']:.4g}  "
              f"ITSE {p['median_itse']:.4g}  IAE {p['median_iae']:.4g}  diverged {p['diverged']}")  # fmt: skip
    if args.out:
        Path(args.out).write_text(json.dumps(json_safe(res), indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


def cmd_headroom(args: argparse.Namespace) -> int:
    """Headroom of gain scheduling on a validation campaign: best single constant, per condition, oracle."""
    from sitl_bridge.evaluation.executors import make_executor
    from sitl_bridge.evaluation.headroom import fly_grid, headroom, headroom_markdown
    from sitl_bridge.output import check_writable, json_safe

    spec, runs, grid = _grid_search_args(args)
    out = check_writable(Path(args.out))
    executor = make_executor("local", args.jobs)
    try:
        done = fly_grid(spec, grid, runs, executor, out / "grid-rows.jsonl",
                        lambda d, t: log.info("headroom: %d/%d flights", d, t) if d % 50 == 0 or d == t else None)  # fmt: skip
    finally:
        executor.close()
    h = headroom(spec, done, runs)
    (out / "headroom.json").write_text(json.dumps(json_safe(h), indent=2) + "\n", encoding="utf-8")
    md = headroom_markdown(h)
    (out / "headroom.md").write_text(md, encoding="utf-8")
    print(md, end="")
    print(f"wrote {out / 'headroom.json'}, {out / 'headroom.md'}")
    return 0


def _sample_rows(rows: list[dict], keys, runs: int) -> dict[str, list[dict]]:
    """The first ``runs`` runs' figures per controller key (what the gates test flies again)."""
    out: dict[str, list[dict]] = {}
    for k in keys:
        mine = sorted((r for r in rows if r["controller"] == k and int(r["run"]) < runs), key=lambda r: int(r["run"]))
        out[k] = [{m: r[m] for m in ("run", "itae", "itse", "diverged", "oscillation", "du_dt_rms")} for r in mine]
    return out


def cmd_gates(args: argparse.Namespace) -> int:
    """The shipping gates of a policy: the test campaign's rows plus every shipped scenario, pass/fail per gate."""
    from sitl_bridge.evaluation.campaign import ROWS_FILE, STATE_FILE, load_campaign
    from sitl_bridge.evaluation.controllers import RBEST_KEY
    from sitl_bridge.evaluation.gates import campaign_gates, fly_scenarios, format_verdict, gate_verdict
    from sitl_bridge.output import json_safe
    from sitl_bridge.paths import scenarios_dir
    from sitl_bridge.policy import CARD_JSON, load_policy, resolve_policy_dir

    pdir, _actor, card = load_policy(args.policy)
    path = Path(args.campaign)
    if not path.is_file() and (scenarios_dir() / path).is_file():
        path = scenarios_dir() / path
    spec = load_campaign(path)
    if spec.rbest is None or RBEST_KEY not in spec.controllers:
        raise UsageError(f"{path}: the gates compare with the best constant: the campaign needs {RBEST_KEY} and [adrc_rbest]")
    flown = resolve_policy_dir(spec.policy).resolve()
    if flown != pdir.resolve():
        raise UsageError(f"{path} flies the policy {flown} but --policy is {pdir}: the campaign's rows and the card would "
                         "belong to two policies (pass --policy the campaign's, or fly a campaign of this one)")  # fmt: skip
    folder = Path(args.dir) if args.dir else Path("runs") / f"campaign-{spec.name}"
    try:
        state = json.loads((folder / STATE_FILE).read_text(encoding="utf-8"))
        lines = (folder / ROWS_FILE).read_text(encoding="utf-8").splitlines()
    except (OSError, ValueError) as exc:
        raise UsageError(f"{folder}: not a flown campaign folder ({exc}); fly it: sitl-bridge campaign {path} --out {folder}") \
            from None
    if state.get("fingerprint") != spec.fingerprint:
        raise UsageError(f"{folder} holds another campaign than {path} (different content): fly it again")
    rows = []
    for line in lines:
        try:
            rows.append(json.loads(line))
        except ValueError:
            log.warning("%s: ignoring a broken line", folder / ROWS_FILE)
    if args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    camp = campaign_gates(rows, confidence=spec.confidence, n_boot=spec.bootstrap, seed=spec.seed)
    if camp["runs"] < spec.runs:
        raise UsageError(f"{folder}: {camp['runs']} of {spec.runs} runs flown for every controller: finish the campaign first")
    scen = fly_scenarios(pdir, jobs=args.jobs)
    verdict = gate_verdict(camp, scen)
    for line in format_verdict(verdict, camp):
        print(line)
    b, wc = spec.rbest
    doc = {
        "campaign": args.campaign,
        "runs": camp["runs"],
        "best_constant": {"key": RBEST_KEY, "b": b, "wc": wc,
                          "source": "sitl-bridge headroom on scenarios/campaigns/realistic-validation.toml"},
        "verdict": "pass" if verdict["passed"] else "fail",
        "best_available": ({"name": "ddpg-adrc"} if verdict["passed"] else {"name": "adrc", "b": b, "wc": wc}),
        "gates": verdict["gates"],
        "campaign_figures": camp,
        "scenarios": scen,
        "sample": {"runs": args.sample, "rows": _sample_rows(rows, camp["keys"].values(), args.sample)},
    }  # fmt: skip
    if args.out:
        Path(args.out).write_text(json.dumps(json_safe(doc), indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.out}")
    if args.write_card:
        card["gates"] = json_safe(doc)
        (pdir / CARD_JSON).write_text(json.dumps(card, indent=2) + "\n", encoding="utf-8")
        print(f"wrote the verdict to {pdir / CARD_JSON}")
    return 0


def register(sub) -> None:
    """Register ``train``, ``card`` and ``best-constant`` on the top-level subparsers."""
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
    options.add_twin(t)
    t.set_defaults(func=cmd_train)

    c = sub.add_parser("card", help="fly a policy card's campaign claim again (policy vs the best constant ADRC)")
    c.add_argument("--policy", default=None, help="policy folder or name (default: the shipped policies/ddpg-adrc)")
    c.add_argument("--campaign", default=None, help="campaign file (default: the card's, campaigns/robustness.toml)")
    c.add_argument("--best", type=float, nargs=2, metavar=("B", "WC"), default=None, help="the constant (b, w_c rad/s)")
    c.add_argument("--runs", type=int, default=None, help="runs of the campaign (default: the campaign's)")
    c.add_argument("--slice", type=int, default=None, help="first runs kept per run for the claim test (default 6)")
    c.add_argument("--jobs", type=int, default=1, help="worker processes")
    c.add_argument("--out", default=None, help="write the claim as JSON here (card.json's campaign_claim layout)")
    c.add_argument("--check", action="store_true", help="compare with the card's figures; exit 1 if any differs")
    c.set_defaults(func=cmd_card)

    b = sub.add_parser("best-constant", help="grid search of the best constant ADRC (b, w_c) on a campaign's first runs")
    b.add_argument("campaign", help="campaign file (a validation campaign, never the test one)")
    b.add_argument("--runs", type=int, default=None, help="first runs flown per point (default: all)")
    b.add_argument("--grid", type=int, nargs=2, metavar=("N_B", "N_WC"), default=(5, 6), help="coarse grid (default 5 6)")
    b.add_argument("--no-refine", action="store_true", help="no 3 x 3 refinement around the best coarse point")
    b.add_argument("--b-bounds", type=float, nargs=2, default=(12.0, 20.0), help="b range, (rad/s^2)/N (the policy's)")
    b.add_argument("--wc-bounds", type=float, nargs=2, default=(20.0, 45.0), help="w_c range, rad/s (the policy's)")
    b.add_argument("--jobs", type=int, default=1, help="worker processes")
    b.add_argument("--top", type=int, default=10, help="points printed")
    b.add_argument("--out", default=None, help="write every point as JSON here")
    b.set_defaults(func=cmd_best_constant)

    h = sub.add_parser("headroom", help="what gain scheduling could earn: best constant overall, per condition, per run (oracle)")
    h.add_argument("campaign", help="campaign file (a validation campaign, never the test one)")
    h.add_argument("--runs", type=int, default=None, help="first runs flown per point (default: all)")
    h.add_argument("--grid", type=int, nargs=2, metavar=("N_B", "N_WC"), default=(4, 4), help="coarse grid (default 4 4)")
    h.add_argument("--no-refine", action="store_true", help="no 3 x 3 refinement around the best coarse point")
    h.add_argument("--b-bounds", type=float, nargs=2, default=(10.0, 22.0), help="b range, (rad/s^2)/N")
    h.add_argument("--wc-bounds", type=float, nargs=2, default=(8.0, 32.0), help="w_c range, rad/s")
    h.add_argument("--jobs", type=int, default=1, help="worker processes")
    h.add_argument("--out", required=True, help="folder: grid-rows.jsonl (resumable), headroom.json, headroom.md")
    h.set_defaults(func=cmd_headroom)

    g = sub.add_parser("gates", help="a policy's shipping gates: the test campaign's rows and every shipped scenario")
    g.add_argument("--campaign", default="campaigns/realistic.toml", help="the test campaign file (default: the realistic one)")
    g.add_argument("--dir", default=None, help="its flown folder (default runs/campaign-<name>)")
    g.add_argument("--policy", default=None, help="policy folder or name (default: the shipped policies/ddpg-adrc)")
    g.add_argument("--jobs", type=int, default=1, help="worker processes for the scenario flights")
    g.add_argument("--sample", type=int, default=3, help="first campaign runs kept on the card for the re-fly test")
    g.add_argument("--out", default=None, help="write the verdict and its figures as JSON here")
    g.add_argument("--write-card", action="store_true", help="write the verdict into the policy's card.json (gates)")
    g.set_defaults(func=cmd_gates)
