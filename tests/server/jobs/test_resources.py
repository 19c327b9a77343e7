"""Resources per run (issue 24): what a run's config asks of the Ray executor."""

from __future__ import annotations

import pytest

from april.config import ConfigError, RunConfig, load_config
from server.jobs.dispatcher import run_resources
from server.settings import Settings


def asked(overrides: dict, **settings) -> tuple[float, float]:
    cfg = load_config(overrides=overrides)
    return run_resources(cfg.model_dump_json(), Settings(viewer=False, **settings))


def test_resources_follow_threads_and_device_unless_the_config_names_them():
    assert asked({"threads": 2, "device": "cpu"}) == (2.0, 0.0)
    assert asked({"device": "cuda"}, ray_gpus_per_run=0.5) == (1.0, 1.0)  # cuda needs a whole GPU
    assert asked({"device": "auto"}, ray_gpus_per_run=0.5) == (1.0, 0.5)
    assert asked({"threads": 2, "resources.cpus": 0.5, "resources.gpus": 0.25}) == (0.5, 0.25)
    assert asked({"device": "cuda", "resources.gpus": 2}) == (1.0, 2.0)


def test_resources_are_validated_at_the_field_and_do_not_block_a_resume():
    with pytest.raises(ConfigError, match="resources.cpus"):
        load_config(overrides={"resources.cpus": 0})
    with pytest.raises(ConfigError, match="resources.gpus"):
        load_config(overrides={"resources.gpus": -1})
    from april.checkpoint import config_key

    a, b = RunConfig(), load_config(overrides={"resources.cpus": 4})
    assert config_key(a) == config_key(b)  # where it runs is not what it trains
