"""The one config tree: validation messages name the field, overrides parse, the reference is current."""

import re
from pathlib import Path

import pytest
from pydantic import ValidationError

from april.config import ConfigError, RunConfig, load_config, parse_override
from april.docs import config_markdown

ROOT = Path(__file__).resolve().parent.parent


def test_defaults_are_valid_and_frozen():
    cfg = RunConfig()
    assert cfg.env.max_steps == 50 and cfg.explore.episodes == 15
    with pytest.raises(ValidationError):
        cfg.seed = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("perception.m=8", r"perception.m: .*less than or equal to 6"),
        ("perception.omega=-1", r"perception.omega: .*greater than or equal to 0"),
        ("a2c.gamma=1.5", r"a2c.gamma: .*less than or equal to 1"),
        ("replay.capacity=0", r"replay.capacity: .*greater than or equal to 1"),
        ("budget.iterations=-3", r"budget.iterations: .*greater than or equal to 0"),
        ('env.name="push"', r"env.name: Input should be 'reach' or 'reach_obstacle'"),
        ('seed="abc"', r"seed: Input should be a valid integer"),
        ("a2c.learning_rate=0.1", r"a2c.learning_rate: Extra inputs are not permitted"),
    ],
)
def test_bad_config_is_refused_with_the_field(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[override])


def test_m_not_above_n_message():
    with pytest.raises(ConfigError, match=r"perception.m: m \(6\) must not exceed n \(5\)"):
        load_config(overrides=["perception.n=5", "perception.m=6"])


def test_overrides_and_files(tmp_path):
    assert parse_override("a2c.lr=3e-4") == ("a2c.lr", 3e-4)
    assert parse_override("env.name=reach_obstacle") == ("env.name", "reach_obstacle")
    with pytest.raises(ConfigError, match="expected key=value"):
        parse_override("a2c.lr")
    f = tmp_path / "c.json"
    f.write_text('{"perception": {"n": 8, "m": 6}, "seed": 2}')
    cfg = load_config(f, ["perception.omega=0.5"])
    assert (cfg.perception.n, cfg.perception.m, cfg.perception.omega, cfg.seed) == (8, 6, 0.5, 2)
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "missing.json")


def test_config_reference_is_current():
    committed = (ROOT / "docs" / "config.md").read_text()
    assert committed.strip() == config_markdown().strip(), (
        "docs/config.md is stale: run `april config --markdown > docs/config.md`"
    )


def test_config_reference_rows_have_four_cells() -> None:
    """A pipe inside a description is escaped, so no row of the field tables splits."""
    rows = [line for line in config_markdown().splitlines() if line.startswith("| `")]
    assert len(rows) > 40
    for line in rows:
        assert len(re.findall(r"(?<!\\)\|", line)) == 5, line


def test_m_default_checked_against_a_smaller_n():
    """n=4 with m left at its default (6) is refused too, not stored."""
    with pytest.raises(ConfigError, match=r"perception.m: m \(6\) must not exceed n \(4\)"):
        load_config(overrides=["perception.n=4"])


@pytest.mark.parametrize(
    ("tree", "where", "message"),
    [
        ({"seed": "1"}, "seed", "valid integer"),
        ({"seed": True}, "seed", "valid integer"),
        ({"perception": {"omega": "0.5"}}, "perception.omega", "valid number"),
        ({"resources": {"gpus": "1"}}, "resources.gpus", "valid number"),
        ({"resources": {"gpus": False}}, "resources.gpus", "valid number"),
        ({"perception": {"finetune": "yes"}}, "perception.finetune", "valid boolean"),
        ({"perception": {"finetune": 1}}, "perception.finetune", "valid boolean"),
        ({"env": {"camera": {"lookat": [1.3, "0.75", 0.55]}}}, "env.camera.lookat", "valid number"),
        ({"perception": {"channels": [16, "32"]}}, "perception.channels", "valid integer"),
        ({"name": "a\x00b"}, "name", "pattern"),
        ({"group": "sweep\nx"}, "group", "pattern"),
    ],
)
def test_json_types_only(tree, where, message):
    """A value of another JSON type than the schema's is refused, as the schema says (issue 35): no
    "1" for a number (pydantic alone takes it as 1), no true for a number, no 1 or "yes" for a
    boolean, no control character in a name or group."""
    with pytest.raises(ValidationError) as err:
        RunConfig.model_validate(tree)
    errors = err.value.errors()
    assert [".".join(map(str, e["loc"])) for e in errors] == [where], errors
    assert message in errors[0]["msg"], errors


def test_json_numbers_and_nulls_still_pass():
    cfg = RunConfig.model_validate(
        {
            "perception": {"omega": 1, "finetune": True, "channels": [8, 16]},
            "resources": {"gpus": None, "cpus": 2},
            "env": {"camera": {"lookat": [1, 0.75, 0.5]}},
            "name": "ok — ü",
        }
    )
    assert cfg.perception.omega == 1.0 and cfg.resources.cpus == 2.0
    assert cfg.env.camera.lookat == (1.0, 0.75, 0.5)
    assert RunConfig.model_validate(cfg.model_dump(mode="json")) == cfg  # a stored config reads back
