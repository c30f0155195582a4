"""Config loading: package defaults (docs/method.md §5 values), profile overlays, user files, and errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from hoflon_cli.config import config_from_dict, config_to_dict, load_config, package_defaults
from hoflon_cli.errors import ConfigError, HoflonError, PlantError
from hoflon_cli.learn.aae import AAEConfig
from hoflon_cli.learn.critic import CriticConfig
from hoflon_cli.learn.iql import IQLConfig
from hoflon_cli.plants import PAPER, POLY, get_plant

CONFIGS = [(CriticConfig, "critic"), (AAEConfig, "aae"), (IQLConfig, "iql")]


def _write(tmp_path: Path, text: str, name: str = "user.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_poly_defaults_are_spec_values() -> None:
    critic = load_config(CriticConfig, POLY, "critic")
    assert (critic.gamma, critic.n_estimators, critic.learning_rate, critic.max_depth) == (
        0.9,
        1600,
        0.03,
        8,
    )
    assert (critic.subsample, critic.colsample_bytree, critic.reg_lambda) == (0.9, 0.9, 1.0)
    assert critic.tree_method == "hist" and critic.holdout_runs == 5
    aae = load_config(AAEConfig, POLY, "aae")
    assert (aae.learning_rate, aae.batch_size, aae.epochs, aae.variant) == (1e-5, 256, 500, "code")
    assert aae.phi_space == "raw"
    iql = load_config(IQLConfig, POLY, "iql")
    assert (iql.gamma, iql.tau, iql.beta, iql.w_max, iql.n_outer, iql.n_irls) == (
        0.95,
        0.9,
        12.0,
        50.0,
        3,
        2,
    )
    assert (iql.q.n_estimators, iql.q.max_depth, iql.q.learning_rate) == (1200, 10, 0.03)
    assert (iql.v.n_estimators, iql.v.max_depth, iql.v.learning_rate) == (800, 8, 0.05)
    assert (iql.policy.n_estimators, iql.policy.max_depth) == (600, 6)
    assert iql.advantage_clip == 0.0


def test_paper_defaults_are_spec_values() -> None:
    critic = load_config(CriticConfig, PAPER, "critic")
    assert (critic.n_estimators, critic.learning_rate, critic.max_depth) == (1200, 0.02, 12)
    assert load_config(AAEConfig, PAPER, "aae").phi_space == "scaled"
    iql = load_config(IQLConfig, PAPER, "iql")
    assert (iql.gamma, iql.tau, iql.beta, iql.advantage_clip) == (0.9, 0.85, 1e-3, 10.0)
    assert (iql.q.n_estimators, iql.q.max_depth, iql.v.n_estimators) == (600, 8, 600)
    assert (iql.policy.n_estimators, iql.policy.max_depth, iql.policy.subsample) == (800, 8, 0.8)


@pytest.mark.parametrize("name", ["poly", "paper"])
def test_small_profile_overlays_only_its_keys(name: str) -> None:
    plant = get_plant(name)
    full = load_config(CriticConfig, plant, "critic")
    small = load_config(CriticConfig, plant, "critic", profile="small")
    assert small.n_estimators < 100 < full.n_estimators
    assert small.subsample == full.subsample  # untouched by the overlay
    assert load_config(AAEConfig, plant, "aae", profile="small").epochs <= 5
    iql = load_config(IQLConfig, plant, "iql", profile="small")
    assert iql.q.n_estimators < 50
    # nested tables merge key by key: the paper policy keeps its subsample 0.8
    expected = 0.8 if name == "paper" else 1.0
    assert iql.policy.subsample == expected


def test_user_file_overrides_and_other_sections_are_ignored(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        "[critic]\nn_estimators = 7\nlearning_rate = 1\n\n[aae]\nepochs = 2\n\n"
        "[control]\nwhatever = 'not read here'\n\n[iql.policy]\nmax_depth = 3\n",
    )
    critic = load_config(CriticConfig, POLY, "critic", path, profile="small")
    assert critic.n_estimators == 7
    assert critic.learning_rate == 1.0 and isinstance(critic.learning_rate, float)
    assert critic.max_depth == 4  # from the small profile
    assert load_config(AAEConfig, POLY, "aae", path).epochs == 2
    iql = load_config(IQLConfig, POLY, "iql", path)
    assert iql.policy.max_depth == 3 and iql.policy.n_estimators == 600
    # a file without the section leaves the defaults alone
    other = _write(tmp_path, "[aae]\nepochs = 2\n", "other.toml")
    assert load_config(CriticConfig, POLY, "critic", other) == load_config(
        CriticConfig, POLY, "critic"
    )


def test_unknown_key_is_named_with_table_and_file(tmp_path: Path) -> None:
    path = _write(tmp_path, "[critic]\nn_trees = 10\n")
    with pytest.raises(ConfigError) as info:
        load_config(CriticConfig, POLY, "critic", path)
    assert str(info.value) == "unknown key 'n_trees' in [critic] of user.toml"
    nested = _write(tmp_path, "[iql.q]\ndepth = 3\n", "nested.toml")
    with pytest.raises(ConfigError, match=r"unknown key 'depth' in \[iql.q\] of nested.toml"):
        load_config(IQLConfig, POLY, "iql", nested)


@pytest.mark.parametrize(
    ("line", "fragment"),
    [
        ('n_estimators = "many"', "'n_estimators' in [critic] of user.toml: expected int, got str"),
        ("n_estimators = 10.5", "expected int, got float"),
        ("n_estimators = true", "expected int, got bool"),
        ("learning_rate = false", "expected float, got bool"),
        ("row_split_r2 = 1", "expected bool, got int"),
        ('tree_method = "gpu"', "expected one of 'hist', 'approx', 'exact'"),
        ("gamma = [0.9]", "expected float, got array"),
    ],
)
def test_wrong_types_name_key_expected_and_given(tmp_path: Path, line: str, fragment: str) -> None:
    path = _write(tmp_path, f"[critic]\n{line}\n")
    with pytest.raises(ConfigError) as info:
        load_config(CriticConfig, POLY, "critic", path)
    assert fragment in str(info.value)
    assert "\n" not in str(info.value)


def test_nested_table_must_be_a_table(tmp_path: Path) -> None:
    path = _write(tmp_path, "[iql]\nq = 3\n")
    with pytest.raises(ConfigError, match="'q' in \\[iql\\] of user.toml: expected a table"):
        load_config(IQLConfig, POLY, "iql", path)
    path = _write(tmp_path, "critic = 3\n", "flat.toml")
    with pytest.raises(ConfigError, match="'critic' must be a table"):
        load_config(CriticConfig, POLY, "critic", path)


def test_unreadable_or_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(CriticConfig, POLY, "critic", tmp_path / "missing.toml")
    bad = _write(tmp_path, "[critic\nn_estimators = 3\n", "bad.toml")
    with pytest.raises(ConfigError, match="invalid TOML in") as info:
        load_config(CriticConfig, POLY, "critic", bad)
    assert "\n" not in str(info.value)
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00[critic]")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_config(CriticConfig, POLY, "critic", binary)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(CriticConfig, POLY, "critic", tmp_path)  # a directory


def test_unknown_profile_and_plant() -> None:
    with pytest.raises(ConfigError, match=r"unknown profile 'huge' \(known: small\)"):
        load_config(CriticConfig, POLY, "critic", profile="huge")
    # an unknown plant never reaches load_config: the registry refuses its name
    with pytest.raises(PlantError, match=r"unknown plant 'boiler' \(known: poly, paper\)"):
        get_plant("boiler")
    with pytest.raises(ConfigError, match="no default configuration 'boiler' in the package"):
        package_defaults("boiler")


def test_any_definition_supplies_its_own_defaults() -> None:
    class Described:
        """What load_config reads of a plant definition: a short name and default tables."""

        short = "boiler"

        def config_tables(self) -> dict:
            return {"critic": {"n_estimators": 3, "n_trees": 1}, "aae": {"epochs": 2}}

    assert load_config(AAEConfig, Described(), "aae").epochs == 2
    assert load_config(IQLConfig, Described(), "iql") == IQLConfig()  # no table: class defaults
    with pytest.raises(ConfigError, match=r"unknown key 'n_trees' in \[critic\] of boiler.toml"):
        load_config(CriticConfig, Described(), "critic")
    with pytest.raises(ConfigError, match=r"unknown profile 'small' \(known: none\)"):
        load_config(AAEConfig, Described(), "aae", profile="small")


def test_config_error_is_a_hoflon_error() -> None:
    assert issubclass(ConfigError, HoflonError)


@pytest.mark.parametrize(("cls", "section"), CONFIGS)
@pytest.mark.parametrize("name", ["poly", "paper"])
def test_dict_round_trip_and_frozen(cls: type, section: str, name: str) -> None:
    config = load_config(cls, get_plant(name), section, profile="small")
    data = config_to_dict(config)
    assert config_from_dict(cls, data) == config
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(config, dataclasses.fields(config)[0].name, None)
    assert cls() is not None  # every field has a default
    with pytest.raises(ConfigError, match="unknown key 'bogus'"):
        config_from_dict(cls, {**data, "bogus": 1})


def test_tuple_fields_from_toml_arrays(tmp_path: Path) -> None:
    @dataclasses.dataclass(frozen=True)
    class Shapes:
        sizes: tuple[int, ...] = (64, 16)
        """Hidden sizes."""

    from hoflon_cli.config import _build, _check_layer

    values = _check_layer(Shapes, {"sizes": [8, 4]}, "shapes", "user.toml")
    assert _build(Shapes, values) == Shapes(sizes=(8, 4))
    with pytest.raises(ConfigError, match="expected array of int, got array"):
        _check_layer(Shapes, {"sizes": [8, "x"]}, "shapes", "user.toml")


@pytest.mark.parametrize(
    ("cls", "section", "text", "message"),
    [
        (
            CriticConfig,
            "critic",
            "gamma = 1.5",
            "invalid value for 'gamma': 1.5 (must be in [0, 1]) in [critic]",
        ),
        (CriticConfig, "critic", "holdout_runs = 0", "'holdout_runs': 0 (must be >= 1)"),
        (AAEConfig, "aae", "learning_rate = 0", "'learning_rate': 0.0 (must be > 0)"),
        (IQLConfig, "iql", "tau = 1", "'tau': 1.0 (must be in (0, 1))"),
        (IQLConfig, "iql", "[iql.q]\nn_estimators = 0", "'n_estimators': 0 (must be >= 1)"),
    ],
)
def test_out_of_range_values(
    tmp_path: Path, cls: type, section: str, text: str, message: str
) -> None:
    body = text if text.startswith("[") else f"[{section}]\n{text}"
    path = _write(tmp_path, body + "\n")
    with pytest.raises(ConfigError) as info:
        load_config(cls, POLY, section, path)
    assert message in str(info.value)
