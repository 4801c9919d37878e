"""Where a spray sortie's time goes, and the step it can be flown at (issue 50 §5).

The sortie of the Monte-Carlo (``agriuav spray --field 200x100 --vehicle heavy-sprayer
--conditions field --n N``): the heavy sprayer with ``paper-adaptive``'s seed over the
200 × 100 m field, each draw in its own mean wind and Dryden turbulence. Measured, warm
(compiled first, the best of ``--repeats``), in one run on this machine:

- **stages**: the plan (rows, ruckig trajectory, tank; NumPy), the closed-loop rollout and
  the deposit on the 1 m grid, for one draw and for a batch of ``--batch`` (vmapped, one
  program);
- **throughput**: sorties/s and vehicle-steps/s of the batch at each physics step ``dt``,
  beside the paper Monte-Carlo's (the paper airframe, ideal, 1024 profiles of 20 s: the
  throughput the issue compares against);
- **convergence**: each step against a reference on the same draws with the randomness
  taken out (``field`` without its sensor noise and turbulence; the mean wind, the motor
  lag, the loop rates, the GNSS delay and the Kalman filter kept), and under ``ideal``:
  the largest distance between the flown paths [m] and the CV's change [points]. In
  float32 against 1 ms (the round-off floor of a 426 s flight), then in float64 against
  0.5 ms (the step's own error). A step is accepted where both stay within 1 mm and 0.1
  CV points (``ACCEPT_M``, ``ACCEPT_CV``); under ``field`` the attitude loop's 500 Hz
  allows 0.5, 1 and 2 ms only.

Writes the ``sortie`` block of ``docs/performance.md``::

    python benchmarks/sortie.py
    python benchmarks/sortie.py --batch 8 --no-doc   # a quick look
"""

from __future__ import annotations

import dataclasses
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from agriuav_jax.field.conditions import (
    IDEAL,
    conditions_from_dict,
    load_conditions,
    with_mean_wind,
)
from agriuav_jax.field.noise import rollout_keys
from agriuav_jax.flight import get_controller
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.mission import rectangle_field
from agriuav_jax.mission.settings import FieldMission
from agriuav_jax.mission.spraying import (
    fly_draws,
    pattern_of,
    prepare,
    release_every,
    sortie_draws,
)
from agriuav_jax.model.families import sample_profiles
from agriuav_jax.model.mass import MassProfile
from agriuav_jax.model.reference import make_reference
from agriuav_jax.model.vehicle import load_vehicle
from agriuav_jax.sim.rollout import SimConfig, batch_rollout, initial_state

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: A step is accepted where the flown path stays this close to 1 ms's [m] ...
ACCEPT_M = 1e-3
#: ... and the CV within this many points.
ACCEPT_CV = 0.1


def _best(f, *args, repeats: int):
    """``f(*args)`` compiled first, then the best wall time [s] of ``repeats`` calls."""
    out = jax.block_until_ready(f(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return out, min(times)


class Job:
    """The spray Monte-Carlo's sortie at step ``dt`` [s] under ``cond``: its setup, and a
    jitted function of ``n`` draws' inputs (:func:`~agriuav_jax.mission.spraying.fly_draws`)."""

    def __init__(self, cond, dt: float, wind_max: float = 6.0):
        self.vehicle = v = load_vehicle("heavy-sprayer")
        lmi, _ = synthesize(v.params)
        gains = get_controller("paper-adaptive").seed(lmi, v.params)
        self.gains = jax.tree.map(lambda x: jnp.asarray(x, jnp.result_type(float)), gains)
        self.cond, self.dt, self.wind_max = cond, dt, wind_max
        self.mission = FieldMission(polygon=rectangle_field(200.0, 100.0)).check()
        self.pattern = pattern_of(v)
        worst = cond
        if cond.wind.on:  # the grid's margin for the strongest wind, as the campaign's
            worst = dataclasses.replace(
                cond, wind=dataclasses.replace(cond.wind, mean=(wind_max, 0.0, 0.0))
            )
        t0 = time.perf_counter()
        self.setup = prepare(v, self.mission, worst, self.pattern, 1.0, dt, release_every(dt))
        self.plan_s = time.perf_counter() - t0
        self.run = jax.jit(
            lambda *d: fly_draws(
                self.setup, v.params, self.gains, cond, self.pattern, self.mission.rate, d
            )
        )

    def draws(self, n: int, seed: int = 0):
        """The first ``n`` draws of ``seed``, as :func:`fly_draws` takes them."""
        d, prof, _ = sortie_draws(
            self.vehicle, self.mission, self.setup.plan, seed, 0, n, self.wind_max, 1.0
        )
        keys = jax.random.key_data(rollout_keys(seed, np.arange(n)))
        f32 = lambda x: jnp.asarray(x, jnp.result_type(float))  # noqa: E731
        return (f32(prof.times), f32(prof.masses), f32(d["wind_speed"]),
                f32(d["wind_towards_deg"]), keys)  # fmt: skip

    @property
    def steps(self) -> int:
        return self.setup.config.n_steps


def stages(job: Job, n: int, repeats: int) -> dict:
    """The whole sortie's and the rollout's warm time [s] for ``n`` draws (the rollout
    alone: the deposit's outputs unused, so compiled away; the difference is the deposit
    and its metrics)."""
    draws = job.draws(n)
    (dose, m), whole = _best(job.run, *draws, repeats=repeats)
    setup = job.setup
    roll = jax.jit(lambda *d: fly_draws(setup, job.vehicle.params, job.gains, job.cond,
                                        job.pattern, job.mission.rate, d,
                                        per_draw=lambda dose, m: m["rmse_z_m"]))  # fmt: skip
    _, rollout = _best(roll, *draws, repeats=repeats)
    return {"whole_s": whole, "rollout_s": rollout, "cv": np.asarray(m["cv"])}


def paper_montecarlo(repeats: int, n: int = 1024, T: float = 20.0) -> float:
    """The paper Monte-Carlo's vehicle-steps/s: the paper airframe and its LMI gains, ideal,
    ``n`` profiles of ``T`` [s] of the families, 1 ms."""
    lmi, _ = synthesize()
    profiles, _ = sample_profiles("mixed", n, 0, T=T)
    ref = make_reference("helix")
    config = SimConfig(T=T, dt=1e-3, save_every=100)
    x0 = initial_state(ref, jnp.result_type(float))
    run = jax.jit(lambda p: batch_rollout(load_vehicle("paper").params, lmi, p, ref, x0, config))
    _, wall = _best(run, profiles, repeats=repeats)
    return n * config.n_steps / wall


def deterministic_field():
    """``field`` without its randomness: no sensor noise, no turbulence (the mean wind,
    the motor lag, the loop rates, the GNSS's rate and delay and the Kalman filter kept)."""
    return conditions_from_dict({
        "preset": "field",
        "gnss": {"position_noise": [0.0] * 3, "velocity_noise": [0.0] * 3},
        "imu": {"rate_noise": 0.0, "attitude_noise_deg": 0.0, "accel_noise": 0.0},
        "wind": {"turbulence": "none"},
    })  # fmt: skip


def convergence(cond, steps: tuple[float, ...], n: int) -> list[dict]:
    """Each step of ``steps`` [s] against the first (1 ms) on ``n`` draws: the largest
    distance between the flown positions at the common samples [m] and the largest change
    of the CV [points], and whether both are within the acceptance."""
    flown = {}
    for dt in steps:
        job = Job(cond, dt)
        run = jax.jit(lambda *d, job=job: fly_draws(
            job.setup, job.vehicle.params, job.gains, cond, job.pattern, job.mission.rate, d,
            per_draw=lambda dose, m: m["cv"]))  # fmt: skip
        roll = jax.jit(lambda *d, job=job: _positions(job, cond, d))
        draws = job.draws(n)
        flown[dt] = (np.asarray(roll(*draws)), np.asarray(run(*draws)))
    base_p, base_cv = flown[steps[0]]
    rows = []
    for dt in steps[1:]:
        p, cv = flown[dt]
        s = min(len(p[0]), len(base_p[0]))
        gap = float(np.max(np.linalg.norm(p[:, :s] - base_p[:, :s], axis=-1)))
        dcv = float(np.max(np.abs(cv - base_cv))) * 100.0
        rows.append({"dt": dt, "gap_m": gap, "dcv_points": dcv,
                     "accepted": gap <= ACCEPT_M and dcv <= ACCEPT_CV})  # fmt: skip
    return rows


def _positions(job: Job, cond, draws):
    """The flown positions (n, S, 3) [m] of ``draws``, each in its own mean wind (the
    chain of :func:`~agriuav_jax.mission.spraying.fly_draw` without the deposit)."""
    setup = job.setup
    x0 = initial_state(setup.plan.ref, jnp.result_type(float))

    def one(times, masses, speed, towards, key_data):
        c = with_mean_wind(cond, speed, -jnp.deg2rad(towards))
        sol = batch_rollout(
            job.vehicle.params, job.gains, MassProfile(times[None], masses[None]),
            setup.plan.ref, x0, setup.config, c, jax.random.wrap_key_data(key_data)[None],
        )  # fmt: skip
        return sol.state[0, :, 0:3]

    return jax.vmap(one)(*draws)


def _row(name: str, against: str, r: dict) -> str:
    return (
        f"| {name} | {against} | {r['dt'] * 1e3:g} ms | {r['gap_m']:.2e} "
        f"| {r['dcv_points']:.2e} | {'yes' if r['accepted'] else 'no'} |"
    )


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--batch", type=int, default=32, help="the batch of sorties (default 32)")
    ap.add_argument("--repeats", type=int, default=3, help="warm calls, the best kept")
    ap.add_argument("--draws", type=int, default=4, help="draws of the convergence test")
    args = ap.parse_args()
    field = load_conditions("field")
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}, {jax.device_count()} device), JAX {jax.__version__}, "
        f"float32, `python benchmarks/sortie.py --batch {args.batch}`: the spray "
        "Monte-Carlo's sortie (the heavy sprayer, `paper-adaptive`'s seed, the 200 × 100 m "
        "field, `field` conditions, a 0.1 s release interval), warm, the best of "
        f"{args.repeats} calls.",
        "",
        "| dt | sortie [s of flight] | steps | plan [s] | 1 sortie: whole [s] | rollout [s] "
        f"| {args.batch} sorties: whole [s] | rollout [s] | sorties/s | vehicle-steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rates = {}
    for dt in (1e-3, 2e-3):
        job = Job(field, dt)
        one = stages(job, 1, args.repeats)
        many = stages(job, args.batch, args.repeats)
        rate = args.batch / many["whole_s"]
        rates[dt] = rate * job.steps
        lines.append(
            f"| {dt * 1e3:g} ms | {job.setup.config.T:.0f} | {job.steps:,} | {job.plan_s:.2f} "
            f"| {one['whole_s']:.2f} | {one['rollout_s']:.2f} | {many['whole_s']:.2f} "
            f"| {many['rollout_s']:.2f} | {rate:.2f} | {rates[dt]:.3g} |"
        )
        print(lines[-1], flush=True)
    mc = paper_montecarlo(args.repeats)
    lines += [
        "",
        f"The paper Monte-Carlo (the paper airframe, ideal, 1024 profiles of 20 s, 1 ms) in "
        f"the same run: {mc:.3g} vehicle-steps/s, {mc / rates[1e-3]:.1f} times the sortie "
        f"batch's at 1 ms. Each sortie step carries the field's flight software (a Kalman "
        f"filter, sensors at their rates, the GNSS delay line, the motor lag, Dryden "
        f"turbulence), the paper's none.",
        "",
        f"Convergence ({args.draws} draws, the same seeds; a step accepted within "
        f"{ACCEPT_M * 1e3:g} mm and {ACCEPT_CV:g} CV points of the reference). In float32 "
        "two steps differ by the round-off that 426 s of flight accumulate; in float64 "
        "against 0.5 ms, by the step's own error:",
        "",
        "| conditions | precision, reference | dt | largest gap of the flown path [m] "
        "| largest CV change [points] | accepted |",
        "|---|---|---|---|---|---|",
    ]
    calm = deterministic_field()
    for r in convergence(calm, (1e-3, 2e-3), args.draws):  # float32: its round-off
        lines.append(_row("field, no noise", "float32, against 1 ms", r))
        print(lines[-1], flush=True)
    jax.config.update("jax_enable_x64", True)  # the step's own error, not float32's
    cases = (("field, no noise", calm, (5e-4, 1e-3, 2e-3)),
             ("ideal", IDEAL, (5e-4, 1e-3, 2e-3, 4e-3, 5e-3, 10e-3)))  # fmt: skip
    for name, cond, steps in cases:
        for r in convergence(cond, steps, args.draws):
            lines.append(_row(name, "float64, against 0.5 ms", r))
            print(lines[-1], flush=True)
    publish(args, lines, ROOT / "docs" / "performance.md", "sortie",
            "## A spray sortie's time (`benchmarks/sortie.py`, issue 50 §5)")  # fmt: skip


if __name__ == "__main__":
    main()
