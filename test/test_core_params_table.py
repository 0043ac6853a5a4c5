"""The parameter table is the one source: config/*.yaml are written from it (keys, values and
comments), the readers check exactly its rules, and the dataclasses take no other defaults."""

import dataclasses
import shutil

import pytest
import yaml
from conftest import CONFIG

from reentry_estimator.core import params
from reentry_estimator.core.assembler import read_assembler
from reentry_estimator.core.case import Aero, EstimatorConfig, read_case, read_estimator, read_node_settings
from reentry_estimator.core.paper import read_groups
from reentry_estimator.core.parameters import FILES, TABLE, Rule
from reentry_estimator.core.params import ParameterError, Reader, Schema, load_params, render, yaml_value
from reentry_estimator.nodes import player, simulator


@pytest.mark.parametrize("name", list(FILES))
def test_config_file_is_what_the_table_writes(name):
    assert (CONFIG / name).read_text(encoding="utf-8") == render(name), (
        f"config/{name} differs from the table: python -m reentry_estimator.core.params --write config/"
    )


@pytest.mark.parametrize("name", list(FILES))
def test_config_file_holds_the_table_defaults(name):
    loaded = load_params(CONFIG / name)
    defaults = {s.name: s.default for s in params.specs_of(FILES[name])}
    assert {k: loaded[k] for k in defaults} == defaults
    assert all(type(loaded[k]) is type(v) for k, v in defaults.items())
    assert {k: v for k, v in loaded.items() if k not in defaults} == FILES[name].overrides


def test_check_fails_naming_a_file_that_disagrees(tmp_path, capsys):
    for name in FILES:
        shutil.copy(CONFIG / name, tmp_path / name)
    assert params.main(["--check", str(tmp_path)]) == 0
    text = (tmp_path / "table1.yaml").read_text(encoding="utf-8")
    assert "d = 1.25 ft" in text
    (tmp_path / "table1.yaml").write_text(text.replace("d = 1.25 ft", "d = 1.26 ft"), encoding="utf-8")
    assert params.main(["--check", str(tmp_path)]) == 1
    assert str(tmp_path / "table1.yaml") in capsys.readouterr().err
    assert params.main(["--write", str(tmp_path)]) == 0
    assert params.main(["--check", str(tmp_path)]) == 0


@pytest.mark.parametrize("action", ["--check", "--write"])
def test_a_folder_that_is_not_there_is_one_line_and_exit_2(tmp_path, capsys, action):
    with pytest.raises(SystemExit) as exit_:
        params.main([action, str(tmp_path / "absent")])
    assert exit_.value.code == 2
    assert f"{tmp_path / 'absent'}: not a directory" in capsys.readouterr().err


def test_a_missing_file_is_named_missing(tmp_path, capsys):
    assert params.main(["--check", str(tmp_path)]) == 1
    assert f"{tmp_path / 'table1.yaml'} (missing)" in capsys.readouterr().err


def test_a_changed_default_in_a_file_fails_the_check(tmp_path):
    path = tmp_path / "estimator.yaml"
    text = (CONFIG / "estimator.yaml").read_text(encoding="utf-8")
    assert "substeps: 4 " in text
    path.write_text(text.replace("substeps: 4 ", "substeps: 5 "), encoding="utf-8")
    assert params.main(["--check", str(tmp_path)]) == 1


@pytest.mark.parametrize(
    "value, text",
    [
        (1e-10, "1.0e-10"),
        (1.4e-6, "1.4e-06"),
        (0.0002, "0.0002"),
        (1, "1"),
        (True, "true"),
        ("", '""'),
        ("kelsey", "kelsey"),
        ("Dt = 0.02", '"Dt = 0.02"'),
        ("/imu", '"/imu"'),
        ([""], '[""]'),
        ([0.0, 1.5], "[0.0, 1.5]"),
        ("true", '"true"'),
    ],
)
def test_values_read_back_as_written(value, text):
    assert yaml_value(value) == text
    assert yaml.safe_load(text) == value and type(yaml.safe_load(text)) is type(value)


def test_readers_read_every_parameter_of_the_table_by_its_rule():
    """What every reader of the package checks is the table's rule, and every row is read by one
    (no dead rows): run over the table's defaults (and a bag for the player), as a node does."""
    schema = Schema({**{s.name: s.default for s in TABLE.values()}, "player.bag": "flight.mcap"})
    for read in (
        read_case,
        read_estimator,
        read_assembler,
        read_node_settings,
        simulator.read_settings,
        player.read_settings,
        read_groups,
    ):
        read(schema)
    assert sorted(schema.fields) == sorted(TABLE)
    for name, rule in schema.fields.items():
        if TABLE[name].rule == Rule.of("numbers"):  # Table 3's list: as long as it is given
            rule = Rule.of("numbers")
        assert rule == TABLE[name].rule, name


def test_get_reads_by_the_table_and_names_the_parameter():
    r = Reader({"vehicle.mass": 0.0}, "vehicle.")
    with pytest.raises(ParameterError, match=r"'vehicle.mass' = 0.0: must be > 0"):
        r.get("mass")
    with pytest.raises(ParameterError, match=r"'vehicle.ixx' is missing"):
        r.get("ixx")
    assert Reader({}, "aero.").get("cm_0") == TABLE["aero.cm_0"].default  # optional: the table's default


def test_estimator_config_has_no_defaults_of_its_own():
    assert all(f.default is dataclasses.MISSING for f in dataclasses.fields(EstimatorConfig))


def test_aero_defaults_are_the_tables():
    for f in dataclasses.fields(Aero):
        if f.default is not dataclasses.MISSING:
            assert TABLE[f"aero.{f.name}"].optional and f.default == TABLE[f"aero.{f.name}"].default


@pytest.mark.parametrize(
    "rule, described",
    [
        (Rule.of("number", positive=True), ("float", 0.0, None, "> 0")),
        (Rule.of("probability"), ("float", 0.0, 1.0, "a probability in (0, 1)")),
        (Rule.of("integer", minimum=1), ("integer", 1, None, ">= 1")),
        (Rule.of("choice", choices=("a", "b")), ("string", None, None, "one of a, b")),
    ],
)
def test_rules_describe_themselves_for_a_descriptor(rule, described):
    assert rule.describe() == described


def test_unknown_rule_is_refused():
    with pytest.raises(ValueError, match="no Reader method 'nonsense'"):
        Rule.of("nonsense").describe()
