"""``agriuav montecarlo``: sharded, resumable Monte-Carlo over sampled payload histories."""

from __future__ import annotations

import math
from pathlib import Path

from ._common import (
    add_distributed,
    add_sim_args,
    conditions_of,
    gains_of,
    join_distributed,
    nonneg_int,
    out_path,
    positive_int,
    sim_config_of,
    vehicle_of,
)


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    from ..ensemble.montecarlo import BLOCK, FAMILIES

    s = sub.add_parser(
        "montecarlo",
        help="thousands of random payload histories: statistics, per-profile CSV, plots",
        description="Sample N mass profiles of a family (SPEC §4) from a seed, simulate them in "
        "chunks sharded across all JAX devices, and write DIR/summary.json (mean, std, median, "
        "p95, p99, max of every SPEC §7 metric; diverged count and rate), DIR/profiles.csv (one "
        "row per profile: family, parameters, metrics), DIR/run.json (timings, devices), "
        "DIR/z_error_percentiles.npz and plots. On a CPU every core becomes a JAX device "
        "unless XLA_FLAGS already sets --xla_force_host_platform_device_count.",
    )
    s.add_argument(
        "--n",
        type=positive_int("--n"),
        required=True,
        help="number of mass profiles (rollouts), >= 1",
    )
    s.add_argument(
        "--family", choices=FAMILIES, default="mixed", help="mass-profile family (default mixed)"
    )
    s.add_argument(
        "--seed", type=nonneg_int("--seed"), default=0, help="sampling seed, >= 0 (default 0)"
    )
    add_sim_args(s)
    s.add_argument(
        "--chunk",
        type=positive_int("--chunk"),
        default=1024,
        help="rollouts per call, >= 1 (memory grows with it; default 1024)",
    )
    s.add_argument(
        "--block",
        type=positive_int("--block"),
        default=BLOCK,
        help=f"rollouts vectorised together on a device (default {BLOCK})",
    )
    s.add_argument("--x64", action="store_true", help="float64 (to check float32 results)")
    add_distributed(s)
    s.add_argument(
        "--out",
        type=out_path,
        default=Path("out/montecarlo"),
        help="output directory (default out/montecarlo); finished chunks are kept in "
        "DIR/chunks until the run completes",
    )
    s.add_argument(
        "--resume",
        action="store_true",
        help="finish an interrupted run in --out (killed, or stopped with Ctrl-C): same "
        "arguments required; the result equals an uninterrupted run's",
    )


def run(args) -> int:
    import jax
    from tqdm import tqdm

    from ..ensemble import montecarlo as mc
    from ..ensemble.campaign import Campaign, gains_digest, run_campaign
    from ..field.conditions import conditions_to_dict
    from ..model.reference import make_reference

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    join_distributed(args)
    n_steps = round(args.T / args.dt)
    cond = conditions_of(args, sim_config_of(args).dt)
    gains, _ = gains_of(args)
    vehicle = vehicle_of(args)
    campaign = Campaign(
        family=args.family,
        n=args.n,
        seed=args.seed,
        T=args.T,
        dt=args.dt,
        save_every=args.save_every or math.gcd(n_steps, 100),
        trajectory=args.trajectory,
        chunk=args.chunk,
        block=args.block,
        x64=bool(args.x64),
        gains=gains_digest(gains),
        conditions=conditions_to_dict(cond),
        vehicle=None if vehicle.is_paper else vehicle.record(),
    )
    profiles = mc.SampledProfiles(  # drawn per chunk, in the vehicle's mass range
        args.family, args.n, args.seed, T=args.T, config=vehicle.family_config()
    )
    bars = []  # the progress bar, opened once the output directory is accepted

    def on_start(done: int, total: int) -> None:
        bars.append(
            tqdm(
                total=total,
                initial=done,
                unit="rollout",
                desc="montecarlo",
                smoothing=0.3,
                disable=jax.process_index() != 0,
            )
        )
        if done:
            bars[0].write(f"resuming: {done} of {total} rollouts already done")

    try:
        summary, run = run_campaign(
            args.out,
            campaign,
            gains,
            profiles,
            None,
            make_reference(args.trajectory),
            resume=args.resume,
            force=args.force,
            progress=lambda k: bars[0].update(k),
            on_start=on_start,
            conditions=cond,
            params=vehicle.params,
        )
    finally:
        for bar in bars:
            bar.close()
    if summary is None:  # several processes: the first one writes the results
        return 0
    d = summary["diverged"]
    m = summary["metrics"]
    print(
        f"{run['rollouts_this_session']} rollouts in {run['wall_s']:.1f} s "
        f"({run['rollouts_per_s']:.0f} rollouts/s, {run['vehicle_steps_per_s']:.3g} "
        f"vehicle-steps/s on {run['devices']} device(s), {run['processes']} process(es))"
    )
    print(
        f"z-RMSE mean {m['rmse_z']['mean']:.4f} m, p95 {m['rmse_z']['p95']:.4f} m; "
        f"xyz-RMSE mean {m['rmse_xyz']['mean']:.4f} m; diverged {d['count']} ({d['rate']:.2%})"
    )
    print(f"wrote {args.out}/")
    return 0
