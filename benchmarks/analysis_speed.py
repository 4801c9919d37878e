"""The certificate and the constrained tuner's guard, timed against a baseline revision
(issue 19 §1–2), with every number of their results compared.

Cases, each in a fresh process (so "cold" includes JAX's compilation) and run twice in it
("warm": the second call):

- ``certify`` of the LMI seed and of ``tuning/results/field_robust/gains.json`` under
  ``ideal`` and ``field``, 9 masses over [0.9 m̂, 3 kg];
- the guard of one constrained tuning step under ``field``
  (:func:`agriuav_jax.tuning.constraints.feasible_step`, field_robust's recipe: decay
  ≥ 0.1 /s, 6 dB disk margins, 5 masses over [0.9 m̂, 3 kg], ``pid9`` + per-axis K_ts
  scales, from field_robust's gains at θ = 0): a step whose candidate is feasible
  (θ = −0.05, one evaluation of the constraints) and one that must be projected
  (θ = +0.05: the constraints, the gradients of the violated slacks, the halved tries).

For the current tree and for ``--baseline-rev`` (a temporary git worktree), alternately.
Every numeric leaf of the two revisions' reports is compared (largest relative
difference, and the fields beyond 1e-6). Writes the ``analysis-speed`` block of
``docs/performance.md``::

    python benchmarks/analysis_speed.py --baseline-rev 0cd57fe
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _docblock import bench_parser, write_block

ROOT = Path(__file__).resolve().parents[1]

_CERTIFY = r"""
import json, sys, time, warnings
warnings.filterwarnings("ignore")
import jax
jax.config.update("jax_enable_x64", True)
import os
import agriuav_jax as ag
here = os.path.dirname(ag.__file__)
if os.path.isdir(os.path.join(here, "gains")):  # the tree in folders (issue 48)
    from agriuav_jax.gains import load_gains
elif os.path.exists(os.path.join(here, "gains_file.py")):
    from agriuav_jax.gains_file import load_gains
else:  # a revision from before the gains files had their module (0cd57fe)
    from agriuav_jax.io import load_gains
gains_name, cond_name, n, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
gains = ag.synthesize()[0] if gains_name == "seed" else load_gains(gains_name)
cond = ag.load_conditions(cond_name)
times = []
for _ in range(2):
    t0 = time.perf_counter()
    certify = ag.certify if callable(ag.certify) else ag.certify.certify
    rep = certify(gains, conditions=cond, n_masses=n, mass_range=(1.0089, 3.0))
    times.append(time.perf_counter() - t0)
json.dump(rep, open(out, "w"))
print(json.dumps({"cold_s": times[0], "warm_s": times[1]}))
"""

_STEP = r"""
import json, sys, time, warnings
warnings.filterwarnings("ignore")
import jax, numpy as np
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import os
import agriuav_jax as ag
here = os.path.dirname(ag.__file__)
if os.path.isdir(os.path.join(here, "gains")):  # the tree in folders (issue 48)
    from agriuav_jax.gains import load_gains
elif os.path.exists(os.path.join(here, "gains_file.py")):
    from agriuav_jax.gains_file import load_gains
else:  # a revision from before the gains files had their module (0cd57fe)
    from agriuav_jax.io import load_gains
from agriuav_jax.tuning import constraints as cs
from agriuav_jax.tuning.parametrization import GainParametrization
seed = load_gains(sys.argv[1])
out = sys.argv[2]
c = cs.Constraints(min_decay_rate=0.1, min_gain_margin_db=6.0, mass_range=(1.0089, 3.0),
                   n_masses=5, conditions=ag.load_conditions("field"))
param = GainParametrization(mode="pid9", ts_axis_scales=True, log_bound=1.0)
theta = np.zeros(param.size)
res, rep = {}, {}
for name, d in (("feasible", -0.05), ("projected", 0.05)):
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        th, projected = cs.feasible_step(c, param, seed, theta, theta + d)
        times.append(time.perf_counter() - t0)
    res[name] = {"cold_s": times[0], "warm_s": times[1]}
    rep[name] = {"theta": [float(x) for x in th], "projected": bool(projected)}
s = cs.slacks(c, param.gains(seed, jnp.asarray(theta)))
rep["slacks"] = [[x.mass, x.channel, x.value, x.omega] for x in s]
json.dump(rep, open(out, "w"))
print(json.dumps(res))
"""


def run_script(code: str, args: list[str], tree: Path, timeout: float | None = None) -> dict | None:
    """Run ``code`` with ``args`` in a fresh process of ``tree``: the JSON of its last line
    of output, or None when it ran past ``timeout`` [s]."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    try:
        out = subprocess.run(
            [sys.executable, "-c", code, *args],
            env=env,
            cwd=tree,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return None
    if out.returncode != 0:
        raise RuntimeError(f"{args}: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _leaves(x, path=""):
    """(path, number) for every numeric leaf of a JSON tree (booleans and text skipped)."""
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _leaves(v, f"{path}.{k}" if path else str(k))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _leaves(v, f"{path}[{i}]")
    elif isinstance(x, int | float) and not isinstance(x, bool):
        yield path, float(x)


def compare(new, old) -> dict:
    """Largest relative difference over the numeric leaves present in both, the leaves
    beyond 1e-6 (path, new, old), and the non-numeric leaves that differ."""
    a, b = dict(_leaves(new)), dict(_leaves(old))
    worst, beyond = 0.0, []
    for k in a.keys() & b.keys():
        x, y = a[k], b[k]
        if not (math.isfinite(x) and math.isfinite(y)):
            continue
        rel = abs(x - y) / max(abs(y), 1e-300) if y != 0 or x != 0 else 0.0
        if abs(x - y) < 1e-12:  # quantities that are zero to rounding
            rel = 0.0
        worst = max(worst, rel)
        if rel > 1e-6:
            beyond.append((k, x, y, rel))
    text = [k for k in _texts(new, old)]
    return {
        "max_rel": worst,
        "beyond": sorted(beyond, key=lambda r: -r[3]),
        "missing": sorted(a.keys() ^ b.keys()),
        "text": text,
    }


def _texts(new, old, path=""):
    if isinstance(new, dict) and isinstance(old, dict):
        for k in new.keys() & old.keys():
            yield from _texts(new[k], old[k], f"{path}.{k}")
    elif isinstance(new, list) and isinstance(old, list) and len(new) == len(old):
        for i, (x, y) in enumerate(zip(new, old, strict=True)):
            yield from _texts(x, y, f"{path}[{i}]")
    elif isinstance(new, str | bool) and new != old:
        yield f"{path}: {new!r} vs {old!r}"


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--baseline-rev", required=True, help="git revision to compare with")
    ap.add_argument("--masses", type=int, default=9, help="certify's grid (default 9)")
    ap.add_argument(
        "--conditions", nargs="+", default=["ideal", "field"], help="certify's conditions"
    )
    args = ap.parse_args()

    robust = str(ROOT / "tuning/results/field_robust/gains.json")
    tmp = Path(tempfile.mkdtemp(prefix="agriuav-speed-"))
    base = tmp / "wt"
    subprocess.run(
        ["git", "worktree", "add", "--detach", "-q", str(base), args.baseline_rev],
        cwd=ROOT,
        check=True,
    )
    trees = {"now": ROOT, "base": base}
    rows, diffs = [], {}
    try:
        for cond in args.conditions:
            for gname, g in (("LMI seed", "seed"), ("field_robust", robust)):
                r = {}
                for rev, tree in trees.items():
                    out = tmp / f"{rev}-{cond}-{g == 'seed'}.json"
                    r[rev] = run_script(_CERTIFY, [g, cond, str(args.masses), str(out)], tree)
                    r[rev]["report"] = json.loads(out.read_text())
                    print(
                        f"certify {gname} {cond} {rev}: {r[rev]['cold_s']:.1f} s cold, "
                        f"{r[rev]['warm_s']:.1f} s warm",
                        flush=True,
                    )
                diffs[f"certify {gname} {cond}"] = compare(r["now"]["report"], r["base"]["report"])
                rows.append((f"certify {gname}, {cond}, {args.masses} masses", r))
        r = {}
        for rev, tree in trees.items():
            out = tmp / f"{rev}-step.json"
            r[rev] = run_script(_STEP, [robust, str(out)], tree)
            r[rev]["report"] = json.loads(out.read_text())
            print(f"step {rev}: {r[rev]}", flush=True)
        diffs["tuning step"] = compare(r["now"]["report"], r["base"]["report"])
        for name in ("feasible", "projected"):
            rows.append(
                (
                    f"tuning step guard, field, 5 masses, {name} candidate",
                    {rev: r[rev][name] for rev in trees},
                )
            )
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=ROOT)

    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), float64; each case in a fresh process, cold = its first "
        "call (JAX compiles), warm = the second.",
        f"Command: `python benchmarks/analysis_speed.py --baseline-rev {args.baseline_rev}`",
        "",
        f"| case | cold now [s] | cold {args.baseline_rev} [s] | speed-up | warm now [s] | "
        f"warm {args.baseline_rev} [s] | speed-up |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in rows:
        n, b = r["now"], r["base"]
        lines.append(
            f"| {name} | {n['cold_s']:.1f} | {b['cold_s']:.1f} | "
            f"{b['cold_s'] / n['cold_s']:.1f}× | {n['warm_s']:.2f} | {b['warm_s']:.2f} | "
            f"{b['warm_s'] / n['warm_s']:.1f}× |"
        )
    lines += [
        "",
        "Results of the two revisions compared (every numeric field of the reports, the "
        "tuning step's θ and the slacks at θ = 0):",
        "",
        "| case | largest relative difference | fields beyond 1e-6 | other fields that differ |",
        "|---|---|---|---|",
    ]
    for name, d in diffs.items():
        beyond = "; ".join(f"{k} {x:.9g} vs {y:.9g}" for k, x, y, _ in d["beyond"][:3])
        if len(d["beyond"]) > 3:
            beyond += f" (+{len(d['beyond']) - 3} more)"
        other = "; ".join(d["text"][:3] + [f"only in one: {k}" for k in d["missing"][:3]])
        lines.append(f"| {name} | {d['max_rel']:.1e} | {beyond or 'none'} | {other or 'none'} |")
    lines.append("")
    text = "\n".join(lines)
    print(text)
    (tmp / "diffs.json").write_text(json.dumps(diffs, indent=1))
    print(f"details: {tmp / 'diffs.json'}")
    if not args.no_doc:
        write_block(
            ROOT / "docs" / "performance.md",
            "analysis-speed",
            text,
            "## Certificates and the constrained tuner (`benchmarks/analysis_speed.py`)",
        )


if __name__ == "__main__":
    main()
