"""params.yaml validation: every bad input names its key, in one line."""

from __future__ import annotations

import copy
import subprocess
import sys

import pytest
import yaml

from hactvq.config import ConfigError, compose_profile, dumps_params, load_params, validate

from .conftest import REPO


def _error(raw: dict) -> str:
    with pytest.raises(ConfigError) as e:
        validate(raw)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_committed_params_are_valid() -> None:
    p = load_params(REPO / "params.yaml")
    assert p.experiment.tasks


def test_params_yaml_is_the_composed_default_profile(params_raw: dict) -> None:
    assert compose_profile("default", REPO / "conf") == params_raw


@pytest.mark.parametrize("profile", ["smoke", "default", "paper"])
def test_every_profile_validates(profile: str) -> None:
    validate(compose_profile(profile, REPO / "conf"))


def test_unknown_key_is_named(params_raw: dict) -> None:
    params_raw["generate_demos"]["n_episode"] = 3
    assert "generate_demos.n_episode: unknown key" in _error(params_raw)


def test_unknown_section_is_named(params_raw: dict) -> None:
    params_raw["trian"] = {}
    assert "trian: unknown key" in _error(params_raw)


def test_wrong_type_is_named(params_raw: dict) -> None:
    params_raw["generate_demos"]["n_episodes"] = "many"
    msg = _error(params_raw)
    assert "generate_demos.n_episodes" in msg and "'many'" in msg


def test_missing_key_is_named(params_raw: dict) -> None:
    del params_raw["label_time"]["bin_size"]
    assert "label_time.bin_size: missing key" in _error(params_raw)


def test_missing_section_is_named(params_raw: dict) -> None:
    del params_raw["sim"]
    assert "sim: missing key" in _error(params_raw)


@pytest.mark.parametrize(
    ("dist", "needle"),
    [
        ({"kind": "uniform", "low": 2.0, "high": 1.0}, "speed_dists.bad: low=2.0 must not exceed"),
        ({"kind": "const", "speed": 0.0}, "speed_dists.bad.speed"),
        ({"kind": "uniform", "low": -1.0, "high": 1.0}, "speed_dists.bad.low"),
        ({"kind": "normal", "mean": 1.0, "std": 0.0, "low": 0.5, "high": 2.0},
         "speed_dists.bad.std"),
        ({"kind": "gamma", "speed": 1.0}, "speed_dists.bad"),
    ],
)
def test_bad_speed_distribution_is_named(params_raw: dict, dist: dict, needle: str) -> None:
    params_raw["speed_dists"]["bad"] = dist
    assert needle in _error(params_raw)


def test_bimodal_weights_must_sum_to_one(params_raw: dict) -> None:
    params_raw["speed_dists"]["bimodal"]["weights"] = [0.5, 0.6]
    assert "speed_dists.bimodal: weights (fast, slow) must sum to 1" in _error(params_raw)


def test_experiment_dists_must_exist(params_raw: dict) -> None:
    params_raw["experiment"]["dists"] = ["uniform", "lognormal"]
    assert "experiment.dists names ['lognormal']" in _error(params_raw)


def test_unknown_task_is_named(params_raw: dict) -> None:
    params_raw["experiment"]["tasks"] = ["transfer_cube", "fold_laundry"]
    msg = _error(params_raw)
    assert "experiment.tasks.1" in msg and "fold_laundry" in msg


def test_zero_episodes_is_named(params_raw: dict) -> None:
    params_raw["generate_demos"]["n_episodes"] = 0
    assert "generate_demos.n_episodes" in _error(params_raw)


def test_overrides_use_hydra_grammar() -> None:
    p = load_params(REPO / "params.yaml", ["generate_demos.n_episodes=3", "sim.cameras=[top]"])
    assert p.generate_demos.n_episodes == 3


def test_override_of_unknown_key_is_named() -> None:
    with pytest.raises(ConfigError, match=r"generate_demos\.n_epis"):
        load_params(REPO / "params.yaml", ["generate_demos.n_epis=3"])


def test_params_dump_has_no_exponents_or_interpolations() -> None:
    text = dumps_params({"a": {"lr": 1e-5, "wd": 0.0001, "tasks": ["x", "y"]}})
    assert "e-" not in text and "0.00001" in text and "[x, y]" in text
    assert yaml.safe_load(text) == {"a": {"lr": 1e-5, "wd": 0.0001, "tasks": ["x", "y"]}}
    assert "${" not in (REPO / "params.yaml").read_text()


def _cli(*args: str, cwd=REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hactvq.cli", *args], cwd=cwd,
                          capture_output=True, text=True)


def test_cli_config_check_ok_and_error(tmp_path, params_raw: dict) -> None:
    ok = _cli("config", "check", str(REPO / "params.yaml"))
    assert ok.returncode == 0 and ok.stdout.strip() == "ok"
    bad = copy.deepcopy(params_raw)
    bad["label_time"]["n_bins"] = -1
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    res = _cli("config", "check", str(path))
    assert res.returncode == 2
    assert "label_time.n_bins" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_cli_compose_writes_a_valid_file(tmp_path) -> None:
    out = tmp_path / "smoke.yaml"
    res = _cli("config", "compose", "smoke", "-o", str(out))
    assert res.returncode == 0, res.stderr
    assert load_params(out).generate_demos.n_episodes < load_params(REPO / "params.yaml") \
        .generate_demos.n_episodes
    assert _cli("config", "compose", "huge").returncode == 2
