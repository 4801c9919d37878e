"""``agriuav reproduce``: the paper's four scenarios, figures and table."""

from __future__ import annotations

from pathlib import Path

from ._common import (
    add_sim_args,
    conditions_of,
    gains_of,
    out_path,
    sim_config_of,
    vehicle_of,
    write_case,
)


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "reproduce",
        help="the paper's four scenarios: figures, metrics and the table",
        description="Run the four paper scenarios with the LMI gains, and again without "
        "integral action (the paper's lasting offset, SPEC §9.12); write per-case figures, "
        "metrics.json and trajectory.npz, and table.md / table.csv / metrics.json. With "
        "--vehicle, its airframe flies the scenarios with their masses mapped linearly from "
        "the paper's [1.121, 3] kg onto its [airframe, maximum take-off] range "
        "(docs/vehicles.md), on gains synthesized for it.",
    )
    add_sim_args(s)
    s.add_argument(
        "--out",
        type=out_path,
        default=Path("out/reproduce"),
        help="output directory (default out/reproduce)",
    )


def run(args) -> int:
    from tqdm import tqdm

    from ..field.conditions import conditions_to_dict
    from ..gains.files import save_gains
    from ..io import check_output_dir, output_dir, write_json
    from ..mission.paper import metrics_table, run_scenarios, without_integral
    from ..model.mass import SCENARIOS
    from ..plots import save_figure, z_error_comparison

    config = sim_config_of(args)
    cond = conditions_of(args, config.dt)
    check_output_dir(args.out, args.force)
    gains, certs = gains_of(args)
    vehicle = vehicle_of(args)
    on = {} if vehicle.is_paper else {"vehicle": vehicle}  # its scaled scenarios
    names = tuple(SCENARIOS)
    with tqdm(total=3, desc="reproduce", unit="stage") as bar:
        bar.set_postfix_str("rollouts (LMI gains)")
        runs = run_scenarios(
            gains, names=names, trajectory=args.trajectory, config=config, conditions=cond, **on
        )
        bar.update()
        bar.set_postfix_str("rollouts (no integral)")
        runs_ni = run_scenarios(
            without_integral(gains),
            names=names,
            trajectory=args.trajectory,
            config=config,
            conditions=cond,
            **on,
        )
        bar.update()
        bar.set_postfix_str("figures")
        results = {}
        with output_dir(args.out, args.force) as tmp:
            for n in names:
                results[n] = write_case(tmp / n, n, runs[n], f"{n} (LMI gains)")
            for n in names:
                key = f"{n}-no-integral"
                results[key] = write_case(tmp / key, key, runs_ni[n], f"{n}, k_i = 0 (paper §4.2)")
            save_figure(z_error_comparison(runs, "z error, LMI gains"), tmp / "z_error.png")
            save_figure(
                z_error_comparison(runs_ni, "z error, k_i = 0"), tmp / "z_error_no_integral.png"
            )
            md, csv = metrics_table(results)
            (tmp / "table.md").write_text(md)
            (tmp / "table.csv").write_text(csv)
            write_json(
                tmp / "metrics.json",
                {
                    "config": {"T": config.T, "dt": config.dt, "trajectory": args.trajectory},
                    "conditions": conditions_to_dict(cond),
                    **({"vehicle": vehicle.record()} if on else {}),
                    "cases": results,
                },
            )
            save_gains(tmp / "gains.json", gains, certs, None if vehicle.is_paper else vehicle)
        bar.update()
    print(md)
    print(f"wrote {args.out}/")
    return 0
