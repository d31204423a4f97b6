"""The config loader: every error names source, key path and reason; --set; shipped configs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from antisway.config import (
    BusSettings,
    Config,
    ConfigError,
    config_from_dict,
    config_reference,
    config_to_dict,
    dump_yaml,
    load_config,
)
from controller import ControllerSettings, EstimatorSettings, Limits, Weights
from model import PlantParams, SettingsError
from sim import Impulse, SimSettings

CONFIG_DIR = Path(__file__).parents[2] / "config"


def _error(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()) -> ConfigError:
    path = tmp_path / "x.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    return info.value


# (YAML, the message expected after "<file>: " or its start, [the reason in it])
ERRORS = [
    ("plant: {ms: 3}", "plant.ms: unknown key (did you mean 'm_s'?)"),
    ("controler: {}", "controler: unknown key (did you mean 'controller'?)"),
    ("sim: {actuator: {lag: 0.1}}", "sim.actuator.lag: unknown key (did you mean 'lag_s'?)"),
    ("bus: {xyzzy: 1}", "bus.xyzzy: unknown key"),
    ("plant: {m_e: heavy}", 'plant.m_e = "heavy": expected a number'),
    ("plant: {l: true}", "plant.l = true: expected a number"),
    ("controller: {horizon: true}", "controller.horizon = true: expected an integer"),
    ("controller: {horizon: 2.5}", "controller.horizon = 2.5: expected an integer"),
    ("plant: {g: .nan}", "plant.g = NaN: expected a number"),
    ("plant: 3", "plant = 3: expected a mapping"),
    ("plant: {configuration: upside_down}", 'plant.configuration = "upside_down": expected one of'),
    (
        "controller: {limits: {force_max: [30, 30]}}",
        "controller.limits.force_max = [30, 30]: expected a list of 3 numbers",
    ),
    ("controller: {limits: {force_max: 30}}", "controller.limits.force_max = 30: expected a list"),
    (
        "controller: {limits: {force_max: [30, x, 60]}}",
        'controller.limits.force_max[1] = "x": expected a number',
    ),
    ("sim: {impulses: [{t: 1}]}", "sim.impulses[0].impulse: missing required key"),
    (
        "sim: {impulses: [{t: 1, impulse: [1, 0]}]}",
        "sim.impulses[0].impulse = [1, 0]: expected a list of 3 numbers",
    ),
    ("sim: {rate_hz: fast}", 'sim.rate_hz = "fast": expected a number or null'),
    ("plant: {m_e: 0}", "plant.m_e = 0.0: ", "> 0"),
    ("plant: {m_s: -0.2}", "plant.m_s = -0.2: ", "> 0"),
    ("plant: {l: 0}", "plant.l = 0.0: ", "> 0"),
    ("controller: {horizon: 0}", "controller.horizon = 0: ", ">= 1"),
    ("controller: {dt: 0}", "controller.dt = 0.0: ", "> 0"),
    (
        "controller: {limits: {force_min: [50, -40, 0]}}",
        "controller.limits.force_min = [50.0, -40.0, 0.0]: "
        "must be below force_max on every axis (x: 50.0 >= 40.0)",
    ),
    (
        "controller: {limits: {sway_deg: 90}}",
        "controller.limits.sway_deg = 90.0: must be in (0, 90)",
    ),
    (
        "sim: {initial_state: [0, 0, 0]}",
        "sim.initial_state = [0.0, 0.0, 0.0]: must have 10 entries",
    ),
    ("sim: {plant: {l: -1}}", "sim.plant.l = -1.0: ", "> 0"),
    (
        "plant: {m_e: 10}",
        "controller.limits.force_max = [40.0, 40.0, 60.0]: "
        "z must be above the weight (m_e+m_s) g = 100.1 N",
    ),
    (  # the defaults' force limits read as speeds: u_z >= 0 m/s could never lower the pole
        "controller: {drive: {mode: speed}}\nsim: {actuator: {mode: speed}}",
        "controller.limits.force_min = [-40.0, -40.0, 0.0]: must be < 0 m/s on every axis "
        "with speed-mode drives",
    ),
    ("bus: {rig: a/b}", 'bus.rig = "a/b": must match [A-Za-z0-9_-]+'),
    ("bus: {mode: router}", "bus.mode = \"router\": expected one of 'peer', 'client'"),
    (
        "bus: {listen: [localhost]}",
        "bus.listen = [\"localhost\"]: endpoint 'localhost' is not like",
    ),
    ("bus: {zenoh_config: nowhere.json5}", "bus.zenoh_config = "),
]


@pytest.mark.parametrize(("text", "expected", "reason"), [(*e, "")[:3] for e in ERRORS])
def test_each_error_names_file_key_value_and_reason(tmp_path, text, expected, reason):
    error = _error(tmp_path, text)
    assert len(error.errors) == 1, error.errors
    assert error.errors[0].startswith(f"{tmp_path / 'x.yaml'}: {expected}"), error.errors
    assert reason in error.errors[0].removeprefix(f"{tmp_path / 'x.yaml'}: {expected}")
    assert isinstance(error, ValueError)


def test_missing_zenoh_config_is_resolved_against_the_file_and_reported(tmp_path):
    error = _error(tmp_path, "bus: {zenoh_config: nowhere.json5}")
    assert (
        str(error)
        == f'{tmp_path / "x.yaml"}: bus.zenoh_config = "{tmp_path}/nowhere.json5": no such file'
    )
    (tmp_path / "tls.json5").write_text("{}")
    (tmp_path / "y.yaml").write_text("bus: {zenoh_config: tls.json5}")
    assert load_config(tmp_path / "y.yaml").bus.zenoh_config == str(tmp_path / "tls.json5")


def test_errors_are_collected_across_sections(tmp_path):
    error = _error(tmp_path, "plant: {ms: 1, l: 0}\ncontroller: {horizon: x}\nbus: {rig: ''}")
    assert len(error.errors) == 3, error.errors
    assert [e.split(": ")[1].split(" ")[0] for e in error.errors] == [
        "plant.ms",
        "controller.horizon",
        "bus.rig",
    ]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("plant:\n  m_e: [1, 2\n", ":3:1: malformed YAML: expected ',' or ']'"),
        ("plant:\n  m_e: 1\n m_s: 2\n", ":3:2: malformed YAML"),
        ("- 1\n- 2\n", ": the top level must be a mapping (got [1, 2])"),
        ("just a string\n", ': the top level must be a mapping (got "just a string")'),
    ],
)
def test_malformed_files(tmp_path, text, expected):
    assert str(_error(tmp_path, text)).startswith(f"{tmp_path / 'x.yaml'}{expected}")


def test_unreadable_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.yaml: cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_empty_file_and_none_give_the_defaults(tmp_path):
    (tmp_path / "empty.yaml").write_text("# nothing\n")
    assert load_config(tmp_path / "empty.yaml") == load_config() == Config()


def test_set_overrides_are_parsed_as_yaml_and_win_over_the_file(tmp_path):
    (tmp_path / "x.yaml").write_text("controller: {horizon: 30, dt: 0.01}")
    cfg = load_config(
        tmp_path / "x.yaml",
        [
            "controller.limits.force_max=[30,30,60]",
            "controller.horizon = 20",
            "controller.weights.force=1e-3",  # YAML 1.1 would read a string
            "sim.rate_hz=200",
            "sim.impulses=[{t: 1.5, impulse: [0.1, 0, 0]}]",
        ],
    )
    assert cfg.controller.limits.force_max == (30.0, 30.0, 60.0)
    assert cfg.controller.horizon == 20
    assert cfg.controller.dt == 0.01
    assert cfg.controller.weights.force == 1e-3
    assert cfg.sim.impulses == (Impulse(t=1.5, impulse=(0.1, 0.0, 0.0)),)
    assert cfg.sim_dt == pytest.approx(0.005)
    assert load_config(None, ["sim.rate_hz=200", "sim.rate_hz=null"]).sim.rate_hz is None


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("controller.horizon=0", "--set: controller.horizon = 0: "),
        ("plant.ms=1", "--set: plant.ms: unknown key (did you mean 'm_s'?)"),
        (
            "controller.limits.force_max=[1,2]",
            "--set: controller.limits.force_max = [1, 2]: expected",
        ),
        ("plant.m_e.x=1", '--set: plant.m_e = {"x": 1}: expected a number'),
        ("controller.horizon", "--set 'controller.horizon': expected KEY.PATH=VALUE"),
        ("=3", "--set '=3': expected KEY.PATH=VALUE"),
        ("plant..m_e=3", "--set 'plant..m_e=3': expected KEY.PATH=VALUE"),
        ("plant.m_e=[1", "--set 'plant.m_e=[1': the value is not valid YAML"),
    ],
)
def test_bad_overrides_name_set(tmp_path, override, expected):
    error = _error(tmp_path, "plant: {m_s: 0.3}", (override,))
    assert len(error.errors) == 1
    assert error.errors[0].startswith(expected), error.errors


def test_file_errors_keep_the_file_name_beside_overrides(tmp_path):
    error = _error(tmp_path, "plant: {l: -1}", ("controller.horizon=0",))
    assert [e.split(" = ")[0] for e in error.errors] == [
        f"{tmp_path / 'x.yaml'}: plant.l",
        "--set: controller.horizon",
    ]


def test_an_override_can_repair_the_file(tmp_path):
    (tmp_path / "x.yaml").write_text("controller: {horizon: 0}")
    assert load_config(tmp_path / "x.yaml", ["controller.horizon=25"]).controller.horizon == 25


def test_shipped_default_is_the_inverted_demo_rig():
    cfg = load_config(CONFIG_DIR / "default.yaml")
    assert cfg.plant.configuration == "inverted"
    assert cfg.bus.rig == "demo"
    # it overrides only what it must: everything else is the types' defaults, but for
    # the weights and the push's drift its pivot encoder needs
    assert cfg.plant == PlantParams()
    pivot_encoder = ControllerSettings(
        weights=Weights(sway=3200.0, sway_rate=20.0),
        estimator=EstimatorSettings(sphere_force_drift=0.001),
    )
    assert (cfg.controller, cfg.sim) == (pivot_encoder, SimSettings())


def test_shipped_hanging_crane():
    cfg = load_config(CONFIG_DIR / "hanging.yaml")
    p, limits, actuator = cfg.plant, cfg.controller.limits, cfg.sim.actuator
    assert (p.m_e, p.m_s, p.l, p.configuration) == (10.0, 5.0, 1.0, "hanging")
    assert cfg.controller.dt * cfg.controller.horizon == pytest.approx(0.8)
    assert limits.force_min[2] < p.total_mass * p.g < limits.force_max[2]
    assert limits.sway_deg == 10.0
    assert cfg.controller.reference.velocity[0] == 0.5
    assert cfg.bus.rig == "crane"
    for lo_c, hi_c, lo_a, hi_a in zip(
        limits.force_min, limits.force_max, actuator.force_min, actuator.force_max, strict=True
    ):
        assert lo_a <= lo_c < hi_c <= hi_a  # the drives saturate after the controller's limits
    assert actuator.force_max[0] > limits.force_max[0]


def _rich_config() -> Config:
    return load_config(
        CONFIG_DIR / "hanging.yaml",
        [
            "sim.impulses=[{t: 1, impulse: [0.5, 0, 0]}, {t: 2.5, impulse: [0, -0.2, 0]}]",
            "sim.initial_state=[0, 0, 0, 0, 0, 0, 0.05, 0, 0, 0]",
            "sim.rate_hz=250",
            "sim.plant.m_s=5.5",
            "bus.connect=[tcp/10.0.0.2:7447, tcp/10.0.0.3:7447]",
        ],
    )


@pytest.mark.parametrize("name", ["default.yaml", "hanging.yaml", None])
def test_dump_yaml_loads_back_equal(tmp_path, name):
    cfg = _rich_config() if name is None else load_config(CONFIG_DIR / name)
    (tmp_path / "shown.yaml").write_text(dump_yaml(cfg))
    assert load_config(tmp_path / "shown.yaml") == cfg


def test_config_to_dict_is_plain_data():
    data = config_to_dict(_rich_config())
    assert yaml.safe_load(yaml.safe_dump(data)) == data  # lists, not tuples; no objects
    assert data["sim"]["impulses"][1] == {"t": 2.5, "impulse": [0.0, -0.2, 0.0]}
    assert config_from_dict(data, "memory") == _rich_config()


def test_config_from_dict_validates_and_does_not_mutate():
    data = {"controller": {"horizon": 0}}
    with pytest.raises(ConfigError, match=r"^reload: controller\.horizon = 0: must be >= 1$"):
        config_from_dict(data, "reload")
    assert data == {"controller": {"horizon": 0}}


def test_truth_and_sim_dt():
    cfg = _rich_config()
    assert cfg.truth == PlantParams(m_e=10.0, m_s=5.5, l=1.0, configuration="hanging")
    assert cfg.plant.m_s == 5.0
    assert cfg.sim_dt == pytest.approx(1 / 250)
    assert Config().sim_dt == ControllerSettings().dt
    assert Config().truth == PlantParams()


NESTED = [
    ("controller.limits.sway_deg", -3, "-3.0", "must be in (0, 90) degrees"),
    ("controller.solver.time_limit_fraction", 2, "2.0", "must be in (0, 1]"),
    ("controller.estimator.jump_gate", 0, "0.0", "must be > 0"),
    ("sim.link.drop", 1.5, "1.5", "must be in [0, 1)"),
    ("sim.wind.gust_time_s", 0, "0.0", "must be > 0"),
    ("sim.plant.l", -1, "-1.0", "must be a finite number > 0"),
    ("controller.weights.sway", 1e20, "1e+20", "must be at most 1e+09"),
    ("sensors.sway.std", 1e308, "1e+308", "must be at most 30 deg"),
    ("controller.delay.max_s", 1e5, "100000.0", "must be at most 1 s"),
    ("controller.delay.steps", 201, "201", "must be at most 1 s of periods (dt = 0.005 s)"),
    ("bus.credentials.sim", {"user": "a b", "password_file": "x"}, '"a b"', "must match"),
]


@pytest.mark.parametrize(("key", "value", "shown", "reason"), NESTED, ids=[n[0] for n in NESTED])
def test_a_refused_value_is_reported_at_its_full_key_path(tmp_path, key, value, shown, reason):
    """The message is built from the type's SettingsError (field, value, reason), at any
    depth, from a file and from --set alike."""
    *parents, name = key.split(".")
    data: dict = {}
    node = data
    for part in parents:
        node = node.setdefault(part, {})
    node[name] = value
    (tmp_path / "x.yaml").write_text(yaml.safe_dump(data))
    full = key + ".user" if key.startswith("bus.") else key
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path / "x.yaml")
    assert len(error.value.errors) == 1, error.value.errors
    assert error.value.errors[0].startswith(f"{tmp_path / 'x.yaml'}: {full} = {shown}: {reason}")
    if not key.startswith("bus."):
        with pytest.raises(ConfigError) as error:
            load_config(None, [f"{key}={json.dumps(value)}"])
        assert error.value.errors[0].startswith(f"--set: {full} = {shown}: {reason}")


def test_the_dataclasses_check_themselves_in_code_too():
    with pytest.raises(SettingsError, match="rig = 'a b': must match") as e:
        BusSettings(rig="a b")
    assert (e.value.field, e.value.value) == ("rig", "a b")
    with pytest.raises(SettingsError, match="z must be below the weight") as e:
        Config(controller=ControllerSettings(limits=Limits(force_min=(-40.0, -40.0, 30.0))))
    assert (e.value.field, e.value.value) == ("controller.limits.force_min", (-40.0, -40.0, 30.0))


def test_reference_covers_every_key_with_its_default_and_a_meaning():
    rows = config_reference()
    keys = [key for key, *_ in rows]
    assert len(keys) == len(set(keys))
    assert rows[0][:3] == ("plant.m_e", "a number", "2.0")
    assert rows[0][3].startswith("end-effector mass, kg")
    assert ("controller.reference.acceleration", "a list of 3 numbers") == rows[
        keys.index("controller.reference.acceleration")
    ][:2]
    assert rows[keys.index("controller.reference.jerk")][3] == "m/s³."
    assert all(doc for *_, doc in rows)
    # every leaf key of the schema is there, and the listed defaults rebuild the defaults
    nested: dict = {}
    for key, _type, default, _doc in rows:
        *sections, leaf = key.split(".")
        node = nested
        for s in sections:
            node = node.setdefault(s, {})
        node[leaf] = json.loads(default)
    assert nested == config_to_dict(Config())


@pytest.mark.parametrize("data", [[1, 2], "text", None])
def test_config_from_dict_rejects_a_non_mapping(data):
    with pytest.raises(ConfigError, match=r"^live: the top level must be a mapping \(got "):
        config_from_dict(data, "live")


def test_binary_file_is_a_config_error(tmp_path):
    (tmp_path / "x.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "x.yaml")


def test_huge_integer_is_an_error_not_a_crash(tmp_path):
    error = _error(tmp_path, f"plant: {{m_e: {10**400}}}")
    assert error.errors[0].startswith(f"{tmp_path / 'x.yaml'}: plant.m_e = 1000")
    assert error.errors[0].endswith(": expected a number")
