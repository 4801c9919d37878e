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
    conditions_of,
    gains_of,
    positive_int,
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
        "--out", type=Path, default=Path("out/tune"), help="output directory (default out/tune)"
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
    import jax
    from tqdm import tqdm

    from .. import plots, tuning
    from ..field.conditions import conditions_from_dict, conditions_to_dict, schedule
    from ..gains_file import gains_to_dict
    from ..io import check_output_dir, write_csv, write_json
    from ..paper import run_scenarios
    from ..recipe import load_recipe
    from ..simulate import SimConfig

    vehicle = vehicle_of(args)
    uav, families = vehicle.params, vehicle.family_config()
    recipe = load_recipe(args.config, m_hat=float(uav.m_hat))
    cond = conditions_from_dict(recipe["conditions"])
    if args.conditions is not None:
        cond = conditions_of(args)
    schedule(cond, recipe["sim"]["dt"])
    recipe["conditions"] = conditions_to_dict(cond)
    out = args.out
    ckpt = out / "checkpoint.npz"
    if args.resume:
        if not ckpt.exists():
            raise ValueError(f"--resume: no checkpoint at {ckpt}")
    else:
        check_output_dir(out, args.force)
    seed_gains, _ = gains_of(args)
    param, loss_cfg, sim, tc, reference, opt = tuning.build(
        recipe, seed_gains, steps=args.steps, batch=args.batch, family_config=families
    )
    from ..tuning.adversary import Adversary, AdversaryConfig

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
    from ..tuning.constraints import Constraints
    from ..tuning.constraints import check as check_constraints

    rc = recipe["constraints"]
    constraints = Constraints.from_recipe(recipe, cond, params=uav, mass_range=vehicle.mass_range)
    lo, hi = vehicle.profile_range
    if not lo <= constraints.mass_range[0] < constraints.mass_range[1] <= hi:
        raise ValueError(
            f"recipe: constraints.mass_range {list(constraints.mass_range)} [kg] must lie in "
            f"vehicle {vehicle.name!r}'s masses [{lo:g}, {hi:g}] kg (an empty range takes its "
            f"[airframe, maximum take-off mass], {list(vehicle.mass_range)})"
        )
    theta0, phase1 = None, None
    if constraints.active:
        jax.config.update("jax_enable_x64", True)  # the linearisation wants float64
        ok, values = check_constraints(constraints, seed_gains)
        if not ok and rc["restore"]:
            from ..tuning.constraints import restore

            print(
                "agriuav tune: the seed gains violate the constraints; phase 1 climbs into "
                "the feasible set",
                file=sys.stderr,
            )
            theta0, phase1 = restore(constraints, param, seed_gains, target=rc["restore_target"])
            ok, values = check_constraints(constraints, param.gains(seed_gains, theta0))
        if not ok:
            print(
                f"agriuav tune: the constraints cannot be met: the "
                f"{'phase-1 gains' if phase1 else 'seed gains'} violate them "
                f"({values}); nothing written",
                file=sys.stderr,
            )
            return 3
    digest_of = {k: v for k, v in recipe.items() if k != "adversary" or adv_cfg.active}
    if not vehicle.is_paper:  # a checkpoint is the vehicle's (the paper's digests unchanged)
        digest_of["vehicle"] = vehicle.digest()
    rid = tuning.recipe_digest(
        {**digest_of, "method": args.method, "steps": tc.steps, "batch": tc.batch}
    )
    out.mkdir(parents=True, exist_ok=True)
    if not args.resume and args.force:
        for f in out.iterdir():
            if f.is_file():
                f.unlink()
    t0 = time.perf_counter()
    bar = tqdm(total=tc.steps, desc=f"tune ({args.method})", unit="step")
    held = {"loss": float("nan")}

    def progress(row):
        if row["heldout_loss"] == row["heldout_loss"]:
            held["loss"] = row["heldout_loss"]
        bar.set_postfix(loss=f"{row['train_loss']:.4f}", heldout=f"{held['loss']:.4f}")
        bar.update(1)

    if args.method == "adam":
        best, hist = tuning.train(
            seed_gains,
            param,
            loss_cfg,
            sim,
            tc,
            reference,
            optimizer=opt,
            grad_mode=recipe["run"]["grad_mode"],
            checkpoint=ckpt,
            resume=args.resume,
            recipe_id=rid,
            progress=progress,
            conditions=cond,
            constraints=constraints,
            theta0=theta0,
            adversary=adversary,
            params=uav,
        )
    else:
        budget = (
            recipe["baseline"]["budget_multiple"]
            * tc.steps
            * tc.batch
            * tuning.gradient_cost(recipe["run"]["grad_mode"], param.size)
        )
        bar.total = max(1, int(budget // (recipe["baseline"]["popsize"] * tc.batch)))
        search = tuning.cmaes_search if args.method == "cmaes" else tuning.random_search
        best, hist = search(
            seed_gains,
            param,
            loss_cfg,
            sim,
            tc,
            reference,
            budget=budget,
            popsize=recipe["baseline"]["popsize"],
            sigma=recipe["baseline"]["sigma"],
            rng_seed=tc.seed,
            progress=progress,
            conditions=cond,
            constraints=constraints,
            theta0=theta0,
            params=uav,
        )
    bar.close()
    wall = time.perf_counter() - t0
    tuned = param.gains(seed_gains, best)
    on = {"params": uav, "family_config": families}
    ev_seed = tuning.evaluate_gains(seed_gains, recipe, reference, cond, **on)
    ev_tuned = tuning.evaluate_gains(tuned, recipe, reference, cond, **on)
    paper_cfg = SimConfig(T=50.0, save_every=10)
    scaled = {} if vehicle.is_paper else {"vehicle": vehicle}  # the scenarios on its range
    before = run_scenarios(seed_gains, config=paper_cfg, conditions=cond, **scaled)
    after = run_scenarios(tuned, config=paper_cfg, conditions=cond, **scaled)
    from ..metrics import metrics_to_dict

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
        "steps": tc.steps,
        "batch": tc.batch,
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
    if adversary is not None:
        report["adversary"] = {
            **dataclasses.asdict(adv_cfg),
            "grad_cost": adversary.grad_cost,
            "worst_z_rmse_last_step": hist.rows[-1]["adversary_worst"],
        }
    g = gains_to_dict(tuned, vehicle=None if vehicle.is_paper else vehicle)
    if constraints.active:  # verify the final gains with the full certificate
        from ..analysis.certify import Requirements, certify

        cert = certify(
            tuned,
            params=uav,
            conditions=cond,
            mass_range=constraints.mass_range,
            n_masses=constraints.n_masses,
            requirements=Requirements(
                min_decay_rate=constraints.min_decay_rate,
                min_gain_margin_db=constraints.min_gain_margin_db,
                lyapunov=constraints.lyapunov,
            ),
        )
        g["closed_loop_certificate"] = {
            "certified": cert["certified"],
            "requirements": cert["requirements"],
            "masses": cert["masses"],
            "decay_rate": cert["decay_rate"],
        }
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
    write_json(out / "gains.json", g)
    write_json(out / "report.json", report)
    header = list(hist.rows[0])
    write_csv(out / "history.csv", header, ([r[k] for k in header] for r in hist.rows))
    plots.save_figure(plots.loss_curves(hist.rows), out / "loss_curves.png")
    plots.save_figure(plots.before_after(before, after), out / "paper_before_after.png")
    change = report["rmse_z_reduction"]
    change = f"{change:.1%} lower" if change >= 0 else f"{-change:.1%} higher"
    print(
        f"held-out mean z-RMSE: seed {ev_seed['rmse_z_mean']:.4f} m -> tuned "
        f"{ev_tuned['rmse_z_mean']:.4f} m ({change}); diverged "
        f"{ev_seed['diverged_rate']:.2%} -> {ev_tuned['diverged_rate']:.2%}; "
        f"{report['rollouts_used']:.0f} rollouts, {wall:.0f} s"
    )
    print(f"wrote {out}/")
    return 0
