"""Builders: what a scenario and a command's choices turn into (FDM configuration, controller).

Every command that flies something -- ``run``, ``up``, the autopilot process, training,
evaluation, replay -- builds its controller and its FDM configuration here, so a choice
means the same everywhere. ``resolve_controller`` is the one place that knows "the best
available controller" for a scenario that names none: the shipped DDPG policy if its card
records that it passed the shipping gates (``card.json["gates"]``, written by
``sitl-bridge gates --write-card``; issue 18), else the best constant ADRC the card names.
A card without a gate verdict keeps the shipped policy (the behaviour before the gates).
"""

from __future__ import annotations

import dataclasses
import json
import logging

from sitl_bridge.config import CONTROLLERS, Scenario
from sitl_bridge.core.controller import AdrcGains, AttitudeController, ControllerSpec, GainScheduler
from sitl_bridge.core.params import NOMINAL
from sitl_bridge.errors import UsageError
from sitl_bridge.policy import CARD_JSON, PolicyError, default_policy_dir, load_scheduler
from sitl_bridge.sim.fdm import FDMConfig

log = logging.getLogger(__name__)


def fdm_config(scenario: Scenario) -> FDMConfig:
    """The FDM configuration a scenario asks for (its [payload] on its twin, when it flies one)."""
    twin = scenario.twin
    return FDMConfig(
        physics_rate_hz=scenario.sim.physics_rate_hz,
        initial_altitude_m=scenario.sim.initial_altitude_m,
        initial_attitude_rad=scenario.sim.initial_attitude_rad,
        mass_scale=scenario.payload.mass_scale if twin is None else scenario.payload.mass_scale * twin.mass_scale,
        inertia_scale=scenario.payload.inertia_scale if twin is None else scenario.payload.inertia_scale * twin.inertia_scale,
        cg_offset_m=scenario.payload.cg_offset_m,
        inertia_axis_scale=_axis_scales(scenario),
        rotor_time_constant_s=scenario.sim.rotor_time_constant_s,
        wind_speed_m_s=scenario.wind.speed_m_s,
        wind_from_rad=scenario.wind.from_rad,
        turbulence=scenario.wind.turbulence,
        seed=scenario.seed,
        payload_slot=scenario.realism.has_payload_events,
    )


def _axis_scales(scenario: Scenario) -> tuple[float, float, float]:
    """Per-axis inertia factors: the scenario's [payload] times its twin's (roll/pitch/yaw b apart)."""
    own = tuple(float(k) for k in scenario.payload.inertia_axis_scale)
    twin = scenario.twin
    if twin is None:
        return own  # type: ignore[return-value]
    return tuple(a * b for a, b in zip(own, twin.inertia_axis_scale, strict=True))  # type: ignore[return-value]


def controller_spec(scenario: Scenario, name: str | None = None) -> ControllerSpec:
    """Controller spec from the scenario's [controller] table, optionally another name.

    ``b``/``b_yaw`` are the model gains of ADRC and MPC alike; ``mpc_*`` keys set the MPC.
    """
    from sitl_bridge.core.controller import MpcGains

    cfg = scenario.controller
    gains = AdrcGains(
        b_roll=cfg.b, b_pitch=cfg.b, b_yaw=cfg.b_yaw,
        wc_roll_rad_s=cfg.wc, wc_pitch_rad_s=cfg.wc, wc_yaw_rad_s=cfg.wc_yaw,
        td_wn_rad_s=cfg.td_wn,
    )  # fmt: skip
    mpc = MpcGains(
        b_roll=cfg.b, b_pitch=cfg.b, b_yaw=cfg.b_yaw,
        horizon=cfg.mpc_horizon, pred_dt_s=cfg.mpc_pred_dt_s,
        q_angle=cfg.mpc_q_angle, q_rate=cfg.mpc_q_rate, r=cfg.mpc_r,
        use_td=cfg.mpc_td, td_wn_rad_s=cfg.td_wn,
    )  # fmt: skip
    return ControllerSpec(name=name or cfg.name, adrc=gains, mpc=mpc)


def make_controller(
    scenario: Scenario, name: str | None = None, scheduler: GainScheduler | None = None
) -> AttitudeController:
    """Build the scenario's controller (``name`` overrides the scenario's choice)."""
    ctrl = AttitudeController(controller_spec(scenario, name), scenario.sim.control_dt_s, NOMINAL, scheduler)
    bind = getattr(scheduler, "bind", None)
    if bind is not None:  # schedulers observing the controller's state (extended policy observation)
        bind(ctrl)
    return ctrl


def best_controller_name(scenario: Scenario, policy: str | None = None) -> str:
    """The controller ``name=None`` stands for (:func:`controller_reason` says why)."""
    return _choice(scenario, policy)[0]


def controller_reason(scenario: Scenario, name: str | None, policy: str | None) -> str:
    """Why the controller a command flies is the one it flies, in a few words."""
    if name is not None:
        return "--controller"
    return _choice(scenario, policy)[1]


def gate_verdict() -> dict | None:
    """The shipped policy's gate verdict (``card.json["gates"]``), or None (no policy, no verdict, unreadable)."""
    p = default_policy_dir() / CARD_JSON
    if not p.is_file():
        return None
    try:
        gates = json.loads(p.read_text(encoding="utf-8")).get("gates")
    except (OSError, ValueError, AttributeError) as exc:
        log.warning("%s: unreadable (%s): no gate verdict", p, exc)
        return None
    if not isinstance(gates, dict) or gates.get("verdict") not in ("pass", "fail"):
        return None
    if gates["verdict"] == "fail":
        best = gates.get("best_available") or {}
        if not all(isinstance(best.get(k), (int, float)) and best[k] > 0 for k in ("b", "wc")):
            log.warning("%s: the gates failed but name no best constant: no gate verdict", p)
            return None
    return gates


def best_available(scenario: Scenario) -> Scenario | None:
    """The scenario with the best constant ADRC in its [controller], when the shipped policy failed its gates (else None)."""
    gates = gate_verdict()
    if scenario.controller.named or gates is None or gates["verdict"] != "fail":
        return None
    best = gates["best_available"]
    cfg = dataclasses.replace(scenario.controller, name="adrc", b=float(best["b"]), wc=float(best["wc"]))
    return dataclasses.replace(scenario, controller=cfg)


def _choice(scenario: Scenario, policy: str | None) -> tuple[str, str]:
    # a given policy, then the scenario's own [controller] name, then the best available
    if policy is not None:
        return "ddpg-adrc", "--policy given"
    if scenario.controller.named:
        return scenario.controller.name, "the scenario's [controller] (--controller picks another)"
    if not default_policy_dir().is_dir():
        return scenario.controller.name, "the scenario names no controller and no policy is shipped"
    gates = gate_verdict()
    if gates is None:
        return "ddpg-adrc", "the scenario names no controller: the shipped policy (its card records no gate verdict)"
    if gates["verdict"] == "pass":
        return "ddpg-adrc", "the scenario names no controller: the shipped policy, which passed the shipping gates"
    best = gates["best_available"]
    failed = ", ".join(k for k, g in (gates.get("gates") or {}).items() if not g.get("passed"))
    return "adrc", (f"the scenario names no controller: the best constant ADRC (b {best['b']:g}, w_c {best['wc']:g} rad/s), "
                    f"because the shipped policy failed its shipping gates ({failed or 'see card.json'})")  # fmt: skip


def resolve_controller(scenario: Scenario, name: str | None, policy: str | None) -> AttitudeController:
    """Build the controller a command asks for; ``name=None`` means the best available.

    Raises
    ------
    UsageError
        Unknown controller name, or a policy that does not load.
    """
    if name is not None and name not in CONTROLLERS:
        raise UsageError(f"unknown controller {name!r} (choose from {', '.join(CONTROLLERS)})")
    if name is None:
        name = best_controller_name(scenario, policy)
        gated = best_available(scenario) if policy is None else None
        if gated is not None:
            return make_controller(gated, "adrc")
    if name == "ddpg-adrc":
        try:
            scheduler = load_scheduler(policy or scenario.controller.policy, scenario)
        except PolicyError as exc:
            raise UsageError(str(exc)) from None
        return make_controller(scenario, "ddpg-adrc", scheduler)
    return make_controller(scenario, name)


def with_duration(scenario: Scenario, duration_s: float | None) -> Scenario:
    """The scenario with its duration overridden (None: unchanged)."""
    if duration_s is None:
        return scenario
    return dataclasses.replace(scenario, duration_s=duration_s)
