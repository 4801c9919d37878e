"""Property-based tests of every file a user hands in (issue 31 §2), with Hypothesis.

Each strategy starts from a valid file (a preset's vehicle and conditions, every
controller's default gains, a ``.params`` file, a mass file, a QGroundControl ``.plan``, a
field boundary, a tuning recipe, an STL
requirement) and mutates it: a value replaced by a wrong type, NaN/inf, a huge or tiny
number, unicode; a key deleted or added; a table nested where a number belongs; the text
truncated. The property, for every loader: it returns a valid object that round-trips
(written, read back, equal) with only finite numbers, or it raises ``ValueError`` (the
project's input error, exit 2 in the CLI). Never another exception.

The loaders run directly, not through the CLI, so the whole module takes seconds; the
profile is fixed (``derandomize``, no example database), so CI sees the same examples on
every run.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agriuav_jax.analysis.stl import parse
from agriuav_jax.field.conditions import (
    PRESETS as CONDITION_PRESETS,
)
from agriuav_jax.field.conditions import (
    conditions_from_dict,
    conditions_to_dict,
)
from agriuav_jax.flight import CONTROLLERS, get_controller
from agriuav_jax.flight.px4 import Px4Gains
from agriuav_jax.gains.autopilot import px4_params_text, read_px4_params
from agriuav_jax.gains.files import gains_to_dict, load_gains
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.model.mass import load_mass_profile
from agriuav_jax.model.vehicle import PRESETS as VEHICLE_PRESETS
from agriuav_jax.model.vehicle import load_vehicle, vehicle_from_dict, vehicle_to_dict
from agriuav_jax.tuning.recipe import validate_recipe

RECIPE = Path(__file__).parents[1] / "tuning" / "paper_robust.toml"
FUZZ = settings(
    max_examples=60,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

#: What a hostile but realistic user puts where a value belongs.
BAD_VALUES = st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 0, -1, 1e-300, 1e300]),
    st.sampled_from([10**400, -(10**400), True, False, None, "", "1.2", "paper", "∞ ü 🚁"]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
    st.text(max_size=8),
    st.lists(st.floats(allow_nan=False, width=32), max_size=4),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)


def _paths(tree, prefix=()):
    """Every path (tuple of keys/indices) to a node of a JSON-like tree, leaves included."""
    out = [prefix] if prefix else []
    if isinstance(tree, dict):
        for k, v in tree.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(tree, list):
        for i, v in enumerate(tree):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def mutated(draw, valid: dict):
    """``valid`` (a JSON-like tree) with one to three mutations."""
    tree = copy.deepcopy(valid)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(tree)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = tree
        for k in path[:-1]:
            parent = parent[k]
        op = draw(st.sampled_from(["replace", "delete", "add", "nest"]))
        key = path[-1]
        if op == "replace":
            parent[key] = draw(BAD_VALUES)
        elif op == "delete" and isinstance(parent, dict):
            del parent[key]
        elif op == "add" and isinstance(parent, dict):
            parent[draw(st.text(min_size=1, max_size=6))] = draw(BAD_VALUES)
        elif op == "nest":
            parent[key] = {"x": parent[key]} if draw(st.booleans()) else [parent[key]]
    return tree


def _finite(tree) -> bool:
    """Every number among the leaves of a pytree or dataclass is finite."""
    leaves = jax.tree.leaves(tree)
    return all(
        bool(np.all(np.isfinite(np.asarray(x, dtype=float))))
        for x in leaves
        if isinstance(x, int | float | np.ndarray | jax.Array) and not isinstance(x, bool)
    )


def _same(a, b) -> bool:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    if jax.tree.structure(a) != jax.tree.structure(b):
        return False
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True))


def _json_file(factory, name: str, obj) -> Path:
    """``obj`` written as JSON to ``name`` in a new temporary directory of ``factory``."""
    path = factory.mktemp("fuzz") / name
    path.write_text(json.dumps(obj))
    return path


def _load_or_refused(load, arg, message: str):
    """``load(arg)``, or ``None`` when it raises the project's input error (``ValueError``)
    with a text matching ``message`` (a regular expression); any other exception fails."""
    try:
        return load(arg)
    except ValueError as exc:
        assert re.search(message, str(exc)), exc
        return None


# -- vehicle and conditions files -------------------------------------------------------------


@pytest.mark.parametrize("preset", sorted(VEHICLE_PRESETS))
@FUZZ
@given(data=st.data())
def test_a_mutated_vehicle_file_is_a_vehicle_that_round_trips_or_a_value_error(preset, data):
    valid = {"preset": preset, **vehicle_to_dict(load_vehicle(preset))}
    raw = data.draw(mutated(valid))
    v = _load_or_refused(vehicle_from_dict, raw, r"^vehicle:")
    if v is None:
        return
    assert _finite(v.params) and math.isfinite(v.max_takeoff_mass)
    assert vehicle_from_dict(vehicle_to_dict(v)) == v


@pytest.mark.parametrize("preset", sorted(CONDITION_PRESETS))
@FUZZ
@given(data=st.data())
def test_mutated_conditions_are_conditions_that_round_trip_or_a_value_error(preset, data):
    valid = {"preset": "ideal", **conditions_to_dict(conditions_from_dict({"preset": preset}))}
    raw = data.draw(mutated(valid))
    c = _load_or_refused(conditions_from_dict, raw, r"^conditions:")
    if c is None:
        return
    assert _finite(c)
    assert conditions_from_dict(conditions_to_dict(c)) == c


# -- gains files, every controller, and .params ------------------------------------------------


@pytest.fixture(scope="module")
def seeds():
    lmi, _ = synthesize()
    return {name: get_controller(name).seed(lmi) for name in sorted(CONTROLLERS)}


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
@FUZZ
@given(data=st.data())
def test_a_mutated_gains_file_is_gains_that_round_trip_or_a_value_error(
    tmp_path_factory, seeds, name, data
):
    valid = json.loads(json.dumps(gains_to_dict(seeds[name])))
    raw = data.draw(mutated(valid))
    g = _load_or_refused(load_gains, _json_file(tmp_path_factory, "gains.json", raw), "gains file")
    if g is None:
        return
    assert _finite(g)
    assert _same(load_gains(_json_file(tmp_path_factory, "back.json", gains_to_dict(g))), g)


@FUZZ
@given(data=st.data())
def test_a_mutated_params_file_is_px4_gains_or_a_value_error(tmp_path_factory, data):
    lines = px4_params_text(Px4Gains()).splitlines()
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["token", "delete", "duplicate", "junk", "truncate"]))
        if op == "token":
            parts = lines[i].split("\t")
            j = data.draw(st.integers(0, len(parts) - 1))
            parts[j] = data.draw(st.sampled_from(["", "nan", "1e400", "-1", "0", "x", "1.5"]))
            lines[i] = "\t".join(parts)
        elif op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "junk":
            lines.insert(i, data.draw(st.text(max_size=20)))
        else:
            lines[i] = lines[i][: data.draw(st.integers(0, len(lines[i])))]
        if not lines:
            break
    f = tmp_path_factory.mktemp("p") / "gains.params"
    f.write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
    g = _load_or_refused(read_px4_params, f, "parameter file")
    if g is None:
        return
    assert _finite(g)
    again = tmp_path_factory.mktemp("p") / "again.params"
    again.write_text(px4_params_text(g))
    assert read_px4_params(again) == g or _same(read_px4_params(again), g)


# -- mass files, recipes, requirements ---------------------------------------------------------


@FUZZ
@given(data=st.data())
def test_a_mutated_mass_file_is_a_profile_or_a_value_error(tmp_path_factory, data):
    valid = {"times": [0.0, 10.0, 10.0, 30.0], "masses": [1.121, 1.121, 2.0, 1.5]}
    raw = data.draw(mutated(valid))
    prof = _load_or_refused(
        load_mass_profile, _json_file(tmp_path_factory, "mass.json", raw), "mass"
    )
    if prof is None:
        return
    assert _finite(prof)
    assert np.all(np.diff(np.asarray(prof.times)) >= 0)


#: A small QGroundControl plan: take-off, speed, sprayer, two waypoints, a survey, RTL.
_PLAN = {
    "fileType": "Plan",
    "version": 1,
    "groundStation": "QGroundControl",
    "mission": {
        "version": 2,
        "cruiseSpeed": 15,
        "hoverSpeed": 5,
        "plannedHomePosition": [47.3977, 8.5456, 488.0],
        "items": [
            {"type": "SimpleItem", "command": 22, "frame": 3,
             "params": [0, 0, 0, None, None, None, 10.0]},
            {"type": "SimpleItem", "command": 178, "frame": 2, "params": [1, 5.0, -1, 0, 0, 0, 0]},
            {"type": "SimpleItem", "command": 216, "frame": 2, "params": [1, 0, 0, 0, 0, 0, 0]},
            {"type": "SimpleItem", "command": 16, "frame": 3,
             "params": [0, 0, 0, None, 47.3986, 8.5456, 10.0]},
            {"type": "ComplexItem", "complexItemType": "survey", "angle": 90.0,
             "polygon": [[47.3979, 8.5456], [47.3979, 8.5461], [47.3984, 8.5461]],
             "TransectStyleComplexItem": {
                 "CameraCalc": {"AdjustedFootprintSide": 6.0, "DistanceToSurface": 3.0},
                 "TurnAroundDistance": 5.0,
                 "VisualTransectPoints": [[47.3979, 8.5455], [47.3979, 8.5462]],
                 "Items": [{"type": "SimpleItem", "command": 16, "frame": 3,
                            "params": [0, 0, 0, None, 47.3979, 8.5455, 3.0]}]}},
            {"type": "SimpleItem", "command": 195, "frame": 3,
             "params": [0, 0, 0, 0, 47.3990, 8.5460, 0]},
            {"type": "SimpleItem", "command": 16, "frame": 3,
             "params": [2, 1.5, 0, 90, 47.3987, 8.5457, None]},
            {"type": "SimpleItem", "command": 211, "frame": 2, "params": [1, 0, 0, 0, 0, 0, 0]},
            {"type": "SimpleItem", "command": 42600, "frame": 2, "params": [1, 4, 5, 1, 0, 0, 0]},
            {"type": "SimpleItem", "command": 197, "frame": 2, "params": [0, 0, 0, 0, 0, 0, 0]},
            {"type": "SimpleItem", "command": 115, "frame": 2, "params": [90, 10, -1, 1, 0, 0, 0]},
            {"type": "SimpleItem", "command": 20, "frame": 3, "params": [0, 0, 0, 0, 0, 0, 0]},
        ],
    },
}  # fmt: skip

#: A fiboa field boundary with a hole (GeoJSON, WGS 84), the seed of the boundary fuzz.
_FIELD = {
    "type": "FeatureCollection",
    "features": [{
        "type": "Feature", "id": "f-1",
        "properties": {"id": "f-1", "determination_datetime": "2026-04-01T00:00:00Z"},
        "geometry": {"type": "Polygon", "coordinates": [
            [[8.0, 47.0], [8.002, 47.0], [8.002, 47.001], [8.0, 47.001], [8.0, 47.0]],
            [[8.0008, 47.0004], [8.0008, 47.0006], [8.0012, 47.0006], [8.0012, 47.0004],
             [8.0008, 47.0004]]]},
    }],
}  # fmt: skip


@FUZZ
@given(data=st.data())
def test_a_mutated_plan_is_a_plan_or_a_value_error(tmp_path_factory, data):
    from agriuav_jax.mission import read_plan

    raw = data.draw(mutated(_PLAN))
    plan = _load_or_refused(read_plan, _json_file(tmp_path_factory, "f.plan", raw), "plan file")
    if plan is None:
        return
    pos = plan.positions()
    assert pos.ndim == 2 and pos.shape[1] == 3 and np.all(np.isfinite(pos))
    assert all(w.speed is None or w.speed > 0 for w in plan.waypoints)
    for s in plan.surveys:
        assert s.spacing > 0 and s.turnaround >= 0 and len(s.polygon) >= 3


@FUZZ
@given(data=st.data())
def test_a_mutated_field_boundary_is_a_field_or_a_value_error(tmp_path_factory, data):
    from agriuav_jax.mission.boundary import read_field

    raw = data.draw(mutated(_FIELD))
    field = _load_or_refused(
        read_field, _json_file(tmp_path_factory, "f.geojson", raw), "field file"
    )
    if field is None:
        return
    assert field.shape.is_valid and field.shape.area > 0.0 and field.area_m2 > 0.0
    assert field.shape.area == pytest.approx(field.area_m2, rel=1e-3)


@FUZZ
@given(data=st.data())
def test_a_mutated_recipe_is_a_recipe_or_a_value_error(data):
    valid = tomllib.loads(RECIPE.read_text())
    raw = data.draw(mutated(valid))
    recipe = _load_or_refused(validate_recipe, raw, r"^recipe:")
    if recipe is None:
        return
    assert isinstance(recipe, dict)
    assert validate_recipe(recipe) == recipe


REQUIREMENT = "always[0,T] (|e_z| <= 0.5 and tilt <= 35 deg) and eventually[0,10] e_xyz <= 0.1"


@FUZZ
@given(data=st.data())
def test_a_mutated_requirement_parses_or_raises_a_value_error(data):
    text = REQUIREMENT
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(text)))
        op = data.draw(st.sampled_from(["insert", "delete", "truncate"]))
        if op == "insert":
            text = text[:i] + data.draw(st.text(max_size=3)) + text[i:]
        elif op == "delete":
            text = text[:i] + text[i + 1 :]
        else:
            text = text[:i]
    req = _load_or_refused(parse, text, "requirement")
    if req is None:
        return
    assert parse(req.text) == req


#: Numbers a user's plan may hold where a number belongs: NaN, infinities, huge, tiny,
#: negative, and the ordinary.
WILD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, -1e9, 1e-300, 1e-9, 0.5, 3.0, 25.0, 150.0, 1e5, 1e9, 1e300]),
)


@st.composite
def renumbered(draw, valid: dict):
    """``valid`` with one to four of its numbers (a param, a frame, a command, a survey's
    field) replaced by a :data:`WILD` number: plans that parse more often than
    :func:`mutated`'s, so the gates after reading are reached."""
    tree = copy.deepcopy(valid)
    numeric = [p for p in _paths(tree) if _leaf_is_number(tree, p)]
    for path in draw(st.lists(st.sampled_from(numeric), min_size=1, max_size=4)):
        parent = tree
        for k in path[:-1]:
            parent = parent[k]
        parent[path[-1]] = draw(WILD)
    return tree


def _leaf_is_number(tree, path) -> bool:
    for k in path:
        tree = tree[k]
    return isinstance(tree, int | float) and not isinstance(tree, bool)


#: The spray plan: ``_PLAN`` without its payload items (a sprayer's mass is its tank's).
_SPRAY_PLAN = copy.deepcopy(_PLAN)
_SPRAY_PLAN["mission"]["items"] = [
    i for i in _PLAN["mission"]["items"] if i.get("command") not in (211, 42600)
]


def _gated(gate, *args):
    """``gate(*args)`` within a second, or ``None`` where it raises ``ValueError``."""
    import time

    t0 = time.perf_counter()
    try:
        return gate(*args)
    except ValueError:
        return None
    finally:
        assert time.perf_counter() - t0 < 1.0


@FUZZ
@given(data=st.data())
def test_a_plan_with_wild_numbers_is_sized_for_both_commands_or_refused(tmp_path_factory, data):
    """Issue 51 §6: a plan's numbers replaced by NaN, infinities, huge and negative values,
    through everything ``simulate --plan`` and ``spray --plan`` check before gains or
    compilation (read, the vehicle's limits, the path's steps; the spray job's mission, its
    capped speeds and its budget): each gate refuses with a ``ValueError`` within a second
    or passes a path and a job of finite sizes within the limits. Never another error."""
    from agriuav_jax.field.conditions import IDEAL
    from agriuav_jax.mission import read_plan
    from agriuav_jax.mission.budget import Budget, capped, sized
    from agriuav_jax.mission.plan_flight import check_steps, plan_path
    from agriuav_jax.mission.spraying import mission_of_plan, pattern_of

    paper, heavy = load_vehicle("paper"), load_vehicle("heavy-sprayer")
    raw = data.draw(renumbered(_PLAN))
    plan = _gated(read_plan, _json_file(tmp_path_factory, "f.plan", raw))
    if plan is not None:  # simulate --plan's gates
        path = _gated(lambda: check_steps(plan_path(plan, limits=paper.limits), 1e-3))
        if path is not None:
            assert np.all(np.isfinite(path.arrivals)) and path.end <= 2e5
            assert np.all(path.waypoints[:, 2] <= paper.limits.ceiling)
            assert np.nanmax(path.speeds) <= paper.limits.speed
    raw = data.draw(renumbered(_SPRAY_PLAN))
    f = _json_file(tmp_path_factory, "s.plan", raw)
    mission = _gated(mission_of_plan, f)
    fitted = mission and _gated(capped, heavy, mission)
    if fitted:  # spray --plan's gates
        e = _gated(sized, heavy, fitted[0], IDEAL, pattern_of(heavy), 1.0, 1e-3, 100, 1,
                   Budget())  # fmt: skip
        if e is not None:
            assert e.cells <= 5e7 and e.waypoints <= 50_000 and e.steps <= 2e8
            assert all(np.isfinite([e.cells, e.flight_s, e.memory, e.steps]))
