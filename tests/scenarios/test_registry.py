"""Contract tests over every registered scenario type, and suite validation."""
from __future__ import annotations

import collections

import gymnasium
import pytest
from gymnasium.utils.env_checker import check_env

from eta_bench.metrics.tables import ABILITIES, ALL_SCENARIO_TYPES
from eta_bench.scenarios import registry
from eta_bench.scenarios.gym import env_id, register_all
from eta_bench.scenarios.registry import ScenarioError
from eta_bench.scenarios.suites import dumps_suite, fresh_suite, load_suite
from eta_bench.sim.world import RouteSpec

TYPES = sorted(registry.all_types())


def test_all_44_bench2drive_types_have_a_builder():
    assert len(ALL_SCENARIO_TYPES) == 44
    assert set(TYPES) == set(ALL_SCENARIO_TYPES)
    for name in TYPES:
        st = registry.get(name)
        assert st.abilities, name
        assert all(name in ABILITIES[a] for a in st.abilities)
        assert st.doc, f"{name} has no docstring"
    assert sum(len(registry.get(t).abilities) == 2 for t in TYPES) == 14


def test_every_type_says_what_it_approximates():
    # The builder docstring's `Bench2Drive:` and `Approximates:` paragraphs.
    assert len(TYPES) == 44
    missing = [n for n in TYPES if not registry.get(n).approximates]
    assert not missing, f"no Approximates: paragraph: {missing}"
    assert not [n for n in TYPES if not registry.get(n).bench2drive]


def test_approximates_is_the_docstring_paragraph_on_one_line():
    st = registry.ScenarioType("X", lambda p, r: None, doc="Bench2Drive: one\n    two.\n\n"
                               "    Approximates: three\n    four.\n\n    More.")
    assert st.bench2drive == "one two." and st.approximates == "three four."
    assert registry.ScenarioType("Y", lambda p, r: None, doc="Plain.").approximates == ""


@pytest.mark.parametrize("name", TYPES)
def test_gymnasium_env_checker(name):
    register_all()
    env = gymnasium.make(env_id(name)).unwrapped
    check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape and obs.dtype.name == "uint8"
    env.close()


@pytest.mark.parametrize("name", TYPES)
def test_default_and_sampled_params_build(name):
    import numpy as np

    from eta_bench.scenarios.gym import make_env

    st = registry.get(name)
    for params in (st.defaults(), st.sample_params(np.random.default_rng(0))):
        env = make_env(RouteSpec("x", name, params, seed=3, town=st.towns[0]))
        env.reset(seed=3)
        assert 40.0 <= env.world.route.length <= 400.0
        for _ in range(20):
            env.tick([0.2, 0.0])


def test_suites_have_the_bench2drive_shape():
    b2d = load_suite("bench2drive220")
    assert len(b2d) == 220
    assert set(collections.Counter(r.type for r in b2d.routes).values()) == {5}
    mini = load_suite("mini")
    assert len(mini) == 44 and len({r.type for r in mini.routes}) == 44
    assert len(load_suite("smoke")) >= 3
    train = load_suite("train")
    assert len(train) >= 1000 and {r.type for r in train.routes} == set(TYPES)
    evaluation = {(r.seed) for s in (b2d, mini) for r in s.routes}
    assert not evaluation & {r.seed for r in train.routes}
    assert not {(r.type, tuple(sorted(r.params.items()))) for r in b2d.routes} & {
        (r.type, tuple(sorted(r.params.items()))) for r in train.routes}


def test_a_fresh_suite_is_new_routes_of_every_type():
    routes = fresh_suite(3, 1)
    assert len(routes) == 3 * 44 and set(collections.Counter(r.type for r in routes).values()) == {3}
    committed = {r.seed for name in ("bench2drive220", "train") for r in load_suite(name).routes}
    assert not committed & {r.seed for r in routes}
    assert not {r.seed for r in routes} & {r.seed for r in fresh_suite(3, 2)}
    b2d = {(r.type, tuple(sorted(r.params.items()))) for r in load_suite("bench2drive220").routes}
    assert not b2d & {(r.type, tuple(sorted(r.params.items()))) for r in routes}
    again = fresh_suite(3, 1)  # a seed gives the same suite
    assert [(r.seed, r.params, r.weather) for r in again] == [(r.seed, r.params, r.weather)
                                                              for r in routes]
    with pytest.raises(ScenarioError, match="per_type"):
        fresh_suite(0, 1)


def _write(tmp_path, text):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return str(p)


def test_malformed_suite_file_names_the_file(tmp_path):
    path = _write(tmp_path, "name = 'x'\n[[route]\nroute_id = 1")
    with pytest.raises(ScenarioError, match="bad.toml: not a valid TOML"):
        load_suite(path)


def test_unknown_type_names_file_route_and_type(tmp_path):
    path = _write(tmp_path, dumps_suite("x", "", [RouteSpec("0007", "Accident")]).replace(
        'type = "Accident"', 'type = "Acident"'))
    with pytest.raises(ScenarioError, match=r"bad.toml: route 0007: unknown scenario type 'Acident'"):
        load_suite(path)


def test_parameter_out_of_range_names_file_route_and_field(tmp_path):
    path = _write(tmp_path, dumps_suite("x", "", [RouteSpec("0003", "Accident", {"distance": 500.0})]))
    with pytest.raises(ScenarioError, match=r"bad.toml: route 0003: parameter 'distance' = 500.0 out of range"):
        load_suite(path)


def test_unknown_parameter_and_bad_field_type(tmp_path):
    path = _write(tmp_path, dumps_suite("x", "", [RouteSpec("0004", "Accident", {"distanse": 60.0})]))
    with pytest.raises(ScenarioError, match=r"route 0004: unknown parameter 'distanse'"):
        load_suite(path)
    path = _write(tmp_path, dumps_suite("x", "", [RouteSpec("0005", "Accident")]).replace(
        "seed = 0", 'seed = "zero"'))
    with pytest.raises(ScenarioError, match=r"route 0005: field 'seed' must be int"):
        load_suite(path)


def test_missing_suite_is_a_clear_error():
    with pytest.raises(ScenarioError, match="suite not found: nosuch"):
        load_suite("nosuch")
