"""What the commands share: argument types, the common arguments, and turning them into a
configuration, conditions and gains."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

__all__ = [
    "out_path",
    "positive_float",
    "nonneg_float",
    "positive_int",
    "nonneg_int",
    "add_controller",
    "add_conditions",
    "add_vehicle",
    "vehicle_of",
    "add_sim_args",
    "number",
    "sim_config_of",
    "conditions_of",
    "gains_of",
    "write_case",
    "flag_names",
]


def number(name: str, kind: type, minimum: float, strict: bool):
    """An argparse type: a finite ``kind`` (int or float) above ``minimum`` (``>`` if strict)."""
    op = ">" if strict else ">="

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        if not (math.isfinite(v) and (v > minimum if strict else v >= minimum)):
            prefix = "finite and " if kind is float else ""
            raise argparse.ArgumentTypeError(
                f"{name} must be {prefix}{op} {minimum:g}, got {text!r}"
            )
        return v

    return parse


def out_path(text: str) -> Path:
    """An argparse type for ``--out``: a path, never empty (an empty one would be the
    working directory, found out only when the results are written)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("--out must name a file or directory, got ''")
    return Path(text)


def positive_float(name: str):
    return number(name, float, 0.0, strict=True)


def nonneg_float(name: str):
    return number(name, float, 0.0, strict=False)


def positive_int(name: str):
    return number(name, int, 1, strict=False)


def nonneg_int(name: str):
    return number(name, int, 0, strict=False)


def add_controller(q) -> None:
    """``--controller NAME`` (the registry's names)."""
    from ..flight import CONTROLLERS

    q.add_argument(
        "--controller",
        choices=sorted(CONTROLLERS),
        default=None,
        help="the flight software (docs/controllers.md): its default (seed) parameters "
        "when no --gains is given, built on the LMI gains; with --gains, the file must "
        "be of it, or a paper file whose K_pid, K_ts it then takes (default: the file's, "
        "else paper)",
    )


def add_conditions(q) -> None:
    """``--conditions {ideal,field,PATH.toml}``."""
    q.add_argument(
        "--conditions",
        default="ideal",
        metavar="{ideal,field,PATH.toml}",
        help="field conditions: motor lag, loop rates, GNSS/IMU sensing, estimator, wind "
        "(a preset or a TOML file naming what differs; docs/field-conditions.md; "
        "default ideal, the paper's plant)",
    )


def add_vehicle(q, check_gains: bool = True) -> None:
    """``--vehicle {paper,heavy-sprayer,PATH.toml}`` and, where gains are read,
    ``--any-vehicle``."""
    q.add_argument(
        "--vehicle",
        default="paper",
        metavar="{paper,heavy-sprayer,PATH.toml}",
        help="the airframe: a preset or a TOML file naming what differs from one "
        "(docs/vehicles.md; default paper, the paper's 1.121 kg quadrotor); its mass range "
        "[airframe, maximum take-off mass] is the default range of the payload",
    )
    if check_gains:
        q.add_argument(
            "--any-vehicle",
            action="store_true",
            help="fly gains made for another vehicle (default: exit 2 when the gains "
            "file's vehicle is not --vehicle)",
        )


def vehicle_of(args):
    """The ``--vehicle`` of a command (the paper's airframe when it has none)."""
    from ..model.vehicle import load_vehicle

    return load_vehicle(getattr(args, "vehicle", "paper"))


def add_distributed(q) -> None:
    """``--distributed`` / ``--coordinator`` / ``--num-processes`` / ``--process-id``: a run
    on several processes or hosts (JAX's multi-process runtime; docs/monte-carlo.md)."""
    q.add_argument(
        "--distributed",
        action="store_true",
        help="join JAX's multi-process runtime, with the coordinator, process count and id "
        "detected from a cluster launcher (SLURM, Open MPI, Kubernetes; docs/monte-carlo.md)",
    )
    q.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        default=None,
        help="several processes: address of process 0's coordinator (with --num-processes "
        "and --process-id); every process runs the same command, process 0 writes",
    )
    q.add_argument(
        "--num-processes",
        type=positive_int("--num-processes"),
        default=None,
        help="several processes: how many take part, >= 1",
    )
    q.add_argument(
        "--process-id",
        type=nonneg_int("--process-id"),
        default=None,
        help="several processes: this one's id in [0, --num-processes)",
    )


def join_distributed(args) -> None:
    """Join JAX's multi-process runtime where the command line asks for it."""
    if args.distributed or args.coordinator is not None:
        from ..ensemble.montecarlo import init_distributed

        init_distributed(args.coordinator, args.num_processes, args.process_id)


def add_sim_args(q) -> None:
    """The arguments of a rollout: trajectory, horizon, step, samples, gains, controller,
    --force, conditions."""
    from ..model.reference import TRAJECTORIES

    q.add_argument(
        "--trajectory",
        choices=sorted(TRAJECTORIES),
        default="helix",
        help="reference trajectory (SPEC §5; default helix)",
    )
    q.add_argument(
        "--T",
        type=positive_float("--T"),
        default=50.0,
        help="horizon [s], a positive multiple of --dt (default 50)",
    )
    q.add_argument(
        "--dt",
        type=positive_float("--dt"),
        default=0.001,
        help="integration step [s] (default 0.001)",
    )
    q.add_argument(
        "--save-every",
        type=positive_int("--save-every"),
        default=None,
        help="keep every N-th step in trajectory.npz (default: 10, or a divisor of T/dt)",
    )
    q.add_argument(
        "--gains",
        type=Path,
        default=None,
        help="gains JSON from 'agriuav synthesize' (default: synthesize now)",
    )
    add_controller(q)
    q.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    add_conditions(q)
    add_vehicle(q)


def sim_config_of(args):
    from ..sim.rollout import SimConfig

    n = round(args.T / args.dt)
    save_every = args.save_every if args.save_every is not None else math.gcd(n, 10)
    return SimConfig(T=args.T, dt=args.dt, save_every=save_every)


def conditions_of(args, dt: float | None = None):
    """The ``--conditions`` of a command, checked against the step ``dt`` [s] when given."""
    from ..field.conditions import load_conditions, schedule

    cond = load_conditions(args.conditions)
    if dt is not None:
        schedule(cond, dt)
    return cond


def recipe_conditions(args, recipe: dict):
    """A recipe's conditions, or the command's ``--conditions`` in their place, checked
    against the recipe's step ``sim.dt`` [s]."""
    from ..field.conditions import conditions_from_dict, schedule

    if args.conditions is not None:
        return conditions_of(args, recipe["sim"]["dt"])
    cond = conditions_from_dict(recipe["conditions"])
    schedule(cond, recipe["sim"]["dt"])
    return cond


def recipe_constraints(recipe: dict, cond, vehicle):
    """The recipe's ``[constraints]`` on ``vehicle`` under ``cond``
    (:class:`~agriuav_jax.tuning.constraints.Constraints`), its mass range checked against
    the vehicle's. **Raises:** ``ValueError`` naming the range."""
    from ..tuning.constraints import Constraints

    constraints = Constraints.from_recipe(
        recipe, cond, params=vehicle.params, mass_range=vehicle.mass_range
    )
    vehicle.check_masses(
        *constraints.mass_range,
        f"recipe: constraints.mass_range {list(constraints.mass_range)}",
        "an empty range takes",
    )
    return constraints


def gains_of(args):
    """The parameters of ``--gains`` (their file names the controller), or the default (seed)
    parameters of ``--controller`` (default ``paper``) on the LMI gains synthesized now for
    ``--vehicle``; with both, the file must be of that controller, or a ``paper`` file whose
    ``K_pid``, ``K_ts`` then seed it. A file made for another vehicle than ``--vehicle``
    (its ``vehicle`` field; none: the paper's) is refused unless ``--any-vehicle``.
    **Returns:** ``(gains, certificates)``."""
    from ..flight import controller_of, get_controller
    from ..gains.files import gains_vehicle, load_gains
    from ..gains.synthesis import synthesize

    wanted = getattr(args, "controller", None)
    vehicle = vehicle_of(args)
    if args.gains is not None:
        gains = load_gains(args.gains)
        made_for = gains_vehicle(args.gains)
        if made_for["digest"] != vehicle.digest() and not getattr(args, "any_vehicle", False):
            if not hasattr(args, "vehicle"):
                raise ValueError(
                    f"the gains file {args.gains} was made for vehicle {made_for['name']!r}: "
                    f"'agriuav {args.command}' flies the paper's airframe only"
                )
            raise ValueError(
                f"the gains file {args.gains} was made for vehicle {made_for['name']!r} "
                f"(digest {made_for['digest']}), not for --vehicle {vehicle.name!r} (digest "
                f"{vehicle.digest()}): synthesize or tune for this vehicle, or pass "
                "--any-vehicle"
            )
        name = controller_of(gains).name
        if wanted is not None and wanted != name and name == "paper":
            # the paper's K_pid, K_ts seed another controller (its defaults on them)
            return get_controller(wanted).seed(gains, vehicle.params), None
        if wanted is not None and wanted != name:
            raise ValueError(
                f"--controller {wanted} but the gains file {args.gains} is of controller "
                f"{name!r} (its field 'controller'): drop one, or give a file of {wanted}"
            )
        return gains, None
    lmi, certs = synthesize(vehicle.params)
    return get_controller(wanted or "paper").seed(lmi, vehicle.params), certs


def write_case(outdir: Path, name: str, sol, title: str) -> dict:
    from ..io import write_json, write_npz
    from ..mission.paper import solution_metrics, trajectory_arrays
    from ..plots import save_figure, scenario_figures

    outdir.mkdir(parents=True, exist_ok=True)
    metrics = solution_metrics(sol)
    write_json(outdir / "metrics.json", metrics)
    write_npz(outdir / "trajectory.npz", **trajectory_arrays(sol))
    for stem, fig in scenario_figures(sol, title).items():
        save_figure(fig, outdir / f"{stem}.png")
    return metrics


def flag_names() -> dict[str, str]:
    """The library's names of what the flags set (:func:`agriuav_jax.io.in_own_words`):
    ``FieldMission.refill`` → ``--refill``, every field of a campaign's settings to its flag,
    ``resume=True`` → ``--resume``; :func:`agriuav_jax.cli.main` says errors with them."""
    import dataclasses

    from ..ensemble.campaign import Campaign
    from ..mission.spray_campaign import SprayCampaign

    names = {
        "resume=True": "--resume",
        "terrain='flat'": "--terrain flat",
        "force=True": "--force",
        "init_distributed.coordinator": "--coordinator",
        "init_distributed.num_processes": "--num-processes",
        "init_distributed.process_id": "--process-id",
        "SprayWeather.wind_max": "--wind-max",
        "SprayWeather.fill_min": "--fill-min",
        "fly_field.cell": "--cell",
        "Budget.max_cells": "--max-cells",
        "Budget.max_waypoints": "--max-waypoints",
        "Budget.max_steps": "--max-steps",
        "Budget.max_memory_gib": "--max-memory",
        "Forecast.speed": "--wind (its speed)",
        "Forecast.towards": "--wind (its heading)",
        "Forecast.speed_spread": "--wind-spread (its speed)",
        "Forecast.heading_spread": "--wind-spread (its heading)",
        "Forecast.wind_max": "--wind-max",
        "PlanLoss.cv": "--cv-weight",
        "PlanLoss.under": "--under-weight",
        "PlanLoss.drift": "--drift-weight",
        "PlanLoss": "the loss (--cv-weight, --under-weight, --drift-weight)",
        "PlanBounds.offset": "--max-offset",
        "optimise.steps": "--steps",
    }
    for field in (
        "angle",
        "spacing",
        "headland",
        "rate",
        "fill",
        "turn",
        "refill",
        "home",
        "height",
        "headland_passes",
        "lead_in",
    ):
        names[f"FieldMission.{field}"] = f"--{field.replace('_', '-')}"
    for owner in (Campaign, SprayCampaign):
        for f in dataclasses.fields(owner):
            names[f"{owner.__name__}.{f.name}"] = f"--{f.name.replace('_', '-')}"
    return names
