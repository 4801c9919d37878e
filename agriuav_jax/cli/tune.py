"""``agriuav tune``: gradient tuning of the gains from a TOML recipe (constraints, adversary,
derivative-free baselines)."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from ..flight import controller_of
from ._common import (
    add_controller,
    add_vehicle,
    gains_of,
    out_path,
    positive_int,
    recipe_conditions,
    recipe_constraints,
    vehicle_of,
)


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "tune",
        help="tune a controller's gains from its seed on random payload histories (a recipe)",
        description="Gradient-based (optax Adam) tuning of K_pid from the LMI seed, robust across "
        "mass-profile families, judged on held-out profiles; or the CMA-ES / random-search "
        "baselines at the same budget. Writes DIR/gains.json (the synthesize format), "
        "DIR/history.csv, DIR/report.json, plots, and DIR/checkpoint.npz every K steps. "
        "A recipe's [constraints] (decay floor [1/s], gain margin [dB], mass range [kg]) hold "
        "at every accepted step; if the seed violates them, phase 1 first climbs into the "
        "feasible set along their gradients. Exit 3 when they cannot be met (nothing "
        "written), 2 for bad input. With --vehicle, every rollout flies that airframe, "
        "the families and the default constraint range are its own, and the gains file "
        "records it.",
    )
    s.add_argument("--config", type=Path, required=True, help="recipe TOML (tuning/*.toml)")
    s.add_argument(
        "--conditions",
        default=None,
        metavar="{ideal,field,PATH.toml}",
        help="field conditions for training and evaluation (default: the recipe's "
        "[conditions], else ideal; docs/field-conditions.md)",
    )
    s.add_argument(
        "--method",
        choices=("adam", "cmaes", "random"),
        default="adam",
        help="optimiser (default adam); the baselines spend the same rollout budget",
    )
    s.add_argument(
        "--steps",
        type=positive_int("--steps"),
        default=None,
        help="training steps (default: the recipe's train.steps)",
    )
    s.add_argument(
        "--batch",
        type=positive_int("--batch"),
        default=None,
        help="profiles per minibatch (default: the recipe's train.batch)",
    )
    s.add_argument(
        "--gains",
        type=Path,
        default=None,
        help="seed gains JSON (default: synthesize the LMI gains now)",
    )
    add_controller(s)
    add_vehicle(s)
    s.add_argument(
        "--out", type=out_path, default=Path("out/tune"), help="output directory (default out/tune)"
    )
    s.add_argument(
        "--no-adversary",
        action="store_true",
        help="ignore the recipe's [adversary] (tune on the mean alone: the comparison of a "
        "min-max recipe)",
    )
    s.add_argument(
        "--resume", action="store_true", help="continue from DIR/checkpoint.npz (same recipe)"
    )
    s.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def run(args) -> int:
    """Tune, in phases: the job (recipe, vehicle, seed, constraints, adversary) → a
    feasible start (phase 1 when the seed violates the constraints) → the optimiser's steps
    with checkpoints → the evaluation (held-out sets, the paper's scenarios, the final
    certificate) → the files."""
    job = _job(args)
    theta0, phase1 = None, None
    if job.constraints.active:
        start = _feasible_start(job)
        if start is None:
            return 3
        theta0, phase1 = start
    rid = _recipe_id(args, job)
    _prepare_output(args)
    t0 = time.perf_counter()
    best, hist = _optimise(args, job, rid, theta0)
    wall = time.perf_counter() - t0
    tuned = job.param.gains(job.seed_gains, best)
    report, before, after = _report(args, job, rid, best, tuned, hist, wall)
    g = _gains_record(args, job, tuned, report, theta0, phase1)
    _write(job.out, g, report, hist, before, after)
    ev_seed, ev_tuned = report["heldout_seed_gains"], report["heldout_tuned_gains"]
    change = report["rmse_z_reduction"]
    change = f"{change:.1%} lower" if change >= 0 else f"{-change:.1%} higher"
    print(
        f"held-out mean z-RMSE: seed {ev_seed['rmse_z_mean']:.4f} m -> tuned "
        f"{ev_tuned['rmse_z_mean']:.4f} m ({change}); diverged "
        f"{ev_seed['diverged_rate']:.2%} -> {ev_tuned['diverged_rate']:.2%}; "
        f"{report['rollouts_used']:.0f} rollouts, {wall:.0f} s"
    )
    if job.task is not None:
        d0, d1 = report["deposit_seed_gains"], report["deposit_tuned_gains"]
        print(
            f"deposit on {d0['n']} sorties: CV {d0['cv_mean']:.2%} -> {d1['cv_mean']:.2%}, "
            f"under-dosed {d0['under_mean']:.2%} -> {d1['under_mean']:.2%}"
        )
    print(f"wrote {job.out}/")
    return 0


@dataclasses.dataclass
class _Job:
    """What a tuning run is, read and checked before any work."""

    vehicle: object  # agriuav_jax.model.vehicle.Vehicle
    recipe: dict
    cond: object  # Conditions
    out: Path
    seed_gains: object
    param: object  # GainParametrization
    loss_cfg: object
    sim: object  # SimConfig
    tc: object  # TrainConfig
    reference: object
    optimizer: object
    adv_cfg: object
    adversary: object  # Adversary or None
    constraints: object  # Constraints
    task: object = None  # tuning.deposit.DepositTask for a [deposit] recipe, else None

    @property
    def on_vehicle(self) -> dict:
        """The keywords that fly a rollout on the job's airframe and families."""
        return {"params": self.vehicle.params, "family_config": self.vehicle.family_config()}


def _job(args) -> _Job:
    """The recipe with the command line's overrides, on the vehicle, with its checks.
    **Raises:** ``ValueError`` naming what is wrong."""
    from .. import tuning
    from ..field.conditions import conditions_to_dict
    from ..io import check_output_dir
    from ..tuning.adversary import Adversary, AdversaryConfig
    from ..tuning.recipe import load_recipe

    vehicle = vehicle_of(args)
    uav, families = vehicle.params, vehicle.family_config()
    recipe = load_recipe(args.config, m_hat=float(uav.m_hat))
    cond = recipe_conditions(args, recipe)
    recipe["conditions"] = conditions_to_dict(cond)
    if args.resume:
        if not (args.out / "checkpoint.npz").exists():
            raise ValueError(f"--resume: no checkpoint at {args.out / 'checkpoint.npz'}")
    else:
        check_output_dir(args.out, args.force)
    seed_gains, _ = gains_of(args)
    param, loss_cfg, sim, tc, reference, opt = tuning.build(
        recipe, seed_gains, steps=args.steps, batch=args.batch, family_config=families
    )
    if args.no_adversary:
        recipe["adversary"]["starts"] = 0
    adv_cfg = AdversaryConfig.from_recipe(recipe)
    adversary = (
        Adversary(adv_cfg, reference, cond, params=uav, family_config=families)
        if adv_cfg.active
        else None
    )
    if adversary is not None and args.method != "adam":
        raise ValueError(
            "adversary.starts > 0 (min-max tuning) needs --method adam; use --no-adversary "
            "for a derivative-free baseline"
        )
    constraints = recipe_constraints(recipe, cond, vehicle)
    task = _deposit_task(args, recipe, vehicle, seed_gains, param, cond, tc, adversary)
    return _Job(
        vehicle=vehicle,
        recipe=recipe,
        cond=cond,
        out=args.out,
        seed_gains=seed_gains,
        param=param,
        loss_cfg=loss_cfg,
        sim=sim,
        tc=tc,
        reference=reference,
        optimizer=opt,
        adv_cfg=adv_cfg,
        adversary=adversary,
        constraints=constraints,
        task=task,
    )


def _deposit_task(args, recipe, vehicle, seed_gains, param, cond, tc, adversary):
    """The deposit objective of a ``[deposit]`` recipe (:mod:`agriuav_jax.tuning.deposit_task`),
    else ``None``. **Raises:** ``ValueError`` naming what a deposit tuning cannot take."""
    from ..tuning.deposit_task import DepositConfig, DepositTask

    cfg = DepositConfig.from_recipe(recipe)
    if not cfg.active:
        return None
    if args.method != "adam":
        raise ValueError("recipe: [deposit] tunes with --method adam (the gradient of the dose)")
    if adversary is not None:
        raise ValueError("recipe: [deposit] tuning takes no [adversary] (adversary.starts = 0)")
    return DepositTask(
        cfg, vehicle, seed_gains, param, cond, batch=tc.batch, seed=tc.seed,
        heldout_n=tc.heldout_n, heldout_seed=tc.heldout_seed, dt=recipe["sim"]["dt"],
    )  # fmt: skip


def _phase1_line(row: dict) -> None:
    """One line on the error stream per phase-1 iteration (a long climb shows it moves)."""
    print(
        f"agriuav tune: phase 1 iteration {row['iter']}: smallest slack {row['min_slack']:.4g}"
        f" (feasible: {row['feasible']}), step {row['step']:.3g}",
        file=sys.stderr,
        flush=True,
    )


def _feasible_start(job: _Job):
    """``(theta0, phase-1 iterations)``: the seed when it meets the constraints, else where
    phase 1 climbed to (``(None, None)`` for the seed itself); ``None`` when the
    constraints cannot be met (the message printed)."""
    import jax

    from ..tuning.constraints import check as check_constraints
    from ..tuning.constraints import restore

    rc = job.recipe["constraints"]
    theta0, phase1 = None, None
    jax.config.update("jax_enable_x64", True)  # the linearisation wants float64
    ok, values = check_constraints(job.constraints, job.seed_gains)
    if not ok and rc["restore"]:
        print(
            "agriuav tune: the seed gains violate the constraints; phase 1 climbs into "
            "the feasible set",
            file=sys.stderr,
        )
        theta0, phase1 = restore(
            job.constraints, job.param, job.seed_gains, target=rc["restore_target"],
            progress=_phase1_line,
        )  # fmt: skip
        ok, values = check_constraints(job.constraints, job.param.gains(job.seed_gains, theta0))
    if not ok:
        print(
            f"agriuav tune: the constraints cannot be met: the "
            f"{'phase-1 gains' if phase1 else 'seed gains'} violate them "
            f"({values}); nothing written",
            file=sys.stderr,
        )
        return None
    return theta0, phase1


def _recipe_id(args, job: _Job) -> str:
    """The digest a checkpoint is tied to: the recipe (its adversary only when active), the
    vehicle (not for the paper's: its digests unchanged), method, steps and batch."""
    from .. import tuning

    digest_of = {
        k: v
        for k, v in job.recipe.items()
        if (k != "adversary" or job.adv_cfg.active) and (k != "deposit" or job.task is not None)
    }
    if not job.vehicle.is_paper:
        digest_of["vehicle"] = job.vehicle.digest()
    return tuning.recipe_digest(
        {**digest_of, "method": args.method, "steps": job.tc.steps, "batch": job.tc.batch}
    )


def _prepare_output(args) -> None:
    """The output directory, emptied of files for ``--force`` (kept for ``--resume``)."""
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.resume and args.force:
        for f in args.out.iterdir():
            if f.is_file():
                f.unlink()


def _optimise(args, job: _Job, rid: str, theta0):
    """The optimiser's run with a progress bar: Adam (checkpointed, resumable) or a
    derivative-free baseline at the same budget. **Returns:** ``(best θ, history)``."""
    from tqdm import tqdm

    from .. import tuning

    recipe, tc = job.recipe, job.tc
    bar = tqdm(total=tc.steps, desc=f"tune ({args.method})", unit="step")
    held = {"loss": float("nan")}

    def progress(row):
        if row["heldout_loss"] == row["heldout_loss"]:
            held["loss"] = row["heldout_loss"]
        bar.set_postfix(loss=f"{row['train_loss']:.4f}", heldout=f"{held['loss']:.4f}")
        bar.update(1)

    common = dict(
        progress=progress,
        conditions=job.cond,
        constraints=job.constraints,
        theta0=theta0,
        params=job.vehicle.params,
    )
    problem = (job.seed_gains, job.param, job.loss_cfg, job.sim, tc, job.reference)
    if args.method == "adam":
        best, hist = tuning.train(
            *problem,
            optimizer=job.optimizer,
            grad_mode=recipe["run"]["grad_mode"],
            checkpoint=job.out / "checkpoint.npz",
            resume=args.resume,
            recipe_id=rid,
            adversary=job.adversary,
            task=job.task,
            **common,
        )
    else:
        budget = (
            recipe["baseline"]["budget_multiple"]
            * tc.steps
            * tc.batch
            * tuning.gradient_cost(recipe["run"]["grad_mode"], job.param.size)
        )
        bar.total = max(1, int(budget // (recipe["baseline"]["popsize"] * tc.batch)))
        search = tuning.cmaes_search if args.method == "cmaes" else tuning.random_search
        best, hist = search(
            *problem,
            budget=budget,
            popsize=recipe["baseline"]["popsize"],
            sigma=recipe["baseline"]["sigma"],
            rng_seed=tc.seed,
            **common,
        )
    bar.close()
    return best, hist


def _report(args, job: _Job, rid: str, best, tuned, hist, wall: float):
    """``report.json``'s content: the held-out sets and the paper's scenarios (the
    vehicle's scaled ones) with the seed and the tuned gains. **Returns:** ``(report,
    scenarios before, after)``."""
    import jax

    from .. import tuning
    from ..mission.paper import run_scenarios
    from ..sim.metrics import metrics_to_dict
    from ..sim.rollout import SimConfig

    recipe, param, seed_gains, vehicle = job.recipe, job.param, job.seed_gains, job.vehicle
    ev_seed = tuning.evaluate_gains(seed_gains, recipe, job.reference, job.cond, **job.on_vehicle)
    ev_tuned = tuning.evaluate_gains(tuned, recipe, job.reference, job.cond, **job.on_vehicle)
    paper_cfg = SimConfig(T=50.0, save_every=10)
    scaled = {} if vehicle.is_paper else {"vehicle": vehicle}  # the scenarios on its range
    before = run_scenarios(seed_gains, config=paper_cfg, conditions=job.cond, **scaled)
    after = run_scenarios(tuned, config=paper_cfg, conditions=job.cond, **scaled)
    report = {
        "method": args.method,
        "grad_mode": (
            tuning.resolve_grad_mode(recipe["run"]["grad_mode"], param.size)
            if args.method == "adam"
            else None
        ),
        "recipe": str(args.config),
        "recipe_id": rid,
        "conditions": recipe["conditions"],
        "steps": job.tc.steps,
        "batch": job.tc.batch,
        "wall_s": wall,
        "rollouts_used": hist.rows[-1]["rollouts"],
        "theta": {k: float(v) for k, v in zip(param.names(), np.asarray(best), strict=True)},
        "heldout_seed_gains": ev_seed,
        "heldout_tuned_gains": ev_tuned,
        "rmse_z_reduction": 1.0 - ev_tuned["rmse_z_mean"] / ev_seed["rmse_z_mean"],
        "paper_scenarios": {
            n: {
                "seed": metrics_to_dict(before[n].metrics),
                "tuned": metrics_to_dict(after[n].metrics),
            }
            for n in before
        },
        "jax": jax.__version__,
    }
    if not vehicle.is_paper:
        report["vehicle"] = vehicle.record()
    if job.task is not None:  # the deposit on the evaluation's sorties, seed and tuned
        ev = recipe["evaluate"]["seed"], recipe["deposit"]["evaluate_n"]
        report["deposit_seed_gains"] = job.task.evaluate(seed_gains, *ev)
        report["deposit_tuned_gains"] = job.task.evaluate(tuned, *ev)
    if job.adversary is not None:
        report["adversary"] = {
            **dataclasses.asdict(job.adv_cfg),
            "grad_cost": job.adversary.grad_cost,
            "worst_z_rmse_last_step": hist.rows[-1]["adversary_worst"],
        }
    return report, before, after


def _gains_record(args, job: _Job, tuned, report: dict, theta0, phase1) -> dict:
    """``gains.json``'s content: the tuned gains, their closed-loop certificate when the
    recipe has constraints (the full check of the final gains, also in ``report``), and how
    they were tuned."""
    from ..gains.files import gains_to_dict

    vehicle, constraints, param, seed_gains = (
        job.vehicle,
        job.constraints,
        job.param,
        job.seed_gains,
    )
    g = gains_to_dict(tuned, vehicle=None if vehicle.is_paper else vehicle)
    if constraints.active:  # verify the final gains with the full certificate
        g["closed_loop_certificate"] = constraints.certificate(tuned)
        report["closed_loop_certificate"] = g["closed_loop_certificate"]
        if phase1 is not None:
            report["phase1"] = {
                "theta": {
                    k: float(v) for k, v in zip(param.names(), np.asarray(theta0), strict=True)
                },
                "iterations": phase1,
            }
    g["tuning"] = {
        "method": args.method,
        "recipe": str(args.config),
        "theta": report["theta"],
        # the seed's parameters (for paper's loops its K_pid, as every file before the registry)
        **(
            {"seed_K_pid": np.asarray(seed_gains.K_pid).tolist()}
            if hasattr(seed_gains, "K_pid")
            else {"seed": controller_of(seed_gains).to_dict(seed_gains)}
        ),
    }
    return g


def _write(out: Path, g: dict, report: dict, hist, before, after) -> None:
    """The run's files: gains, report, history (CSV) and the two figures."""
    from .. import plots
    from ..io import write_csv, write_json

    write_json(out / "gains.json", g)
    write_json(out / "report.json", report)
    header = list(hist.rows[0])
    write_csv(out / "history.csv", header, ([r[k] for k in header] for r in hist.rows))
    plots.save_figure(plots.loss_curves(hist.rows), out / "loss_curves.png")
    plots.save_figure(plots.before_after(before, after), out / "paper_before_after.png")
