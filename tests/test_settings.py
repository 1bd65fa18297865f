"""One source per setting: the command lines are generated from the settings dataclasses (every
field with its default and its help), the experiments' presets are TOML files that name
registered algorithms, and a new algorithm needs one registry entry to be trained, coloured and
run by the experiments it names."""

from __future__ import annotations

import argparse
import dataclasses
import json
from importlib.resources import files
from pathlib import Path

import pytest

from sb3_ctd import IQL
from sb3_ctd.cli import build_parser, main
from sb3_ctd.experiments import booths, ctd, ctu, plotting, presets
from sb3_ctd.registry import algorithms as registry
from sb3_ctd.registry.models import check_hyperparameters
from sb3_ctd.settings import (
    ExperimentSettings,
    SettingsError,
    TrainSettings,
    add_arguments,
    flag,
    from_args,
    setting_names,
)

REQUIRED = ["iql", "--env", "SPBMaze-v0", "--seed", "3", "--out", "run"]


def subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    (commands,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return commands.choices[name]


def actions(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {action.dest: action for action in parser._actions}


# ---------------------------------------------------------------------------- the generated parsers
def test_the_train_parser_has_every_setting_with_its_default_and_its_help():
    train = subparser(build_parser(), "train")
    by_dest, text = actions(train), train.format_help()
    for f in dataclasses.fields(TrainSettings):
        action = by_dest[f.name]
        assert action.help is not None and f.metadata["help"].split(" (")[0] in action.help
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            assert action.required or not action.option_strings  # --seed, --out, --env; ALGO
        elif f.default_factory is dataclasses.MISSING:
            assert action.default == f.default
            if f.default is not None:
                assert f"default: {f.default}" in " ".join(text.split())
    assert flag("env_id") in by_dest["env_id"].option_strings and by_dest["algo"].option_strings == []
    # every run default is the dataclass's
    defaults = from_args(TrainSettings, train.parse_args(REQUIRED))
    assert defaults == TrainSettings(algo="iql", env_id="SPBMaze-v0", seed=3, out=Path("run"))
    assert (defaults.episodes, defaults.n_envs, defaults.eval_freq, defaults.checkpoint_freq) == (
        12_000,
        8,
        20,
        500,
    )


def test_a_setting_added_or_changed_in_the_dataclass_shows_in_help_and_parses():
    @dataclasses.dataclass(frozen=True)
    class Extended(TrainSettings):
        n_envs: int = dataclasses.field(default=3, metadata={"help": "envs at once", "minimum": 1})
        warmup: int = dataclasses.field(default=7, metadata={"help": "warm-up episodes", "minimum": 0})

    parser = argparse.ArgumentParser(prog="x")
    add_arguments(parser, Extended)
    text = " ".join(parser.format_help().split())
    assert "--warmup WARMUP warm-up episodes (default: 7)" in text
    assert "--n-envs N_ENVS envs at once (default: 3)" in text
    settings = from_args(Extended, parser.parse_args(REQUIRED))
    assert (settings.warmup, settings.n_envs) == (7, 3)
    assert from_args(Extended, parser.parse_args([*REQUIRED, "--warmup", "2"])).warmup == 2
    assert "--warmup 7" in " ".join(settings.argv())  # and the recorded command says it
    with pytest.raises(SettingsError, match="warmup must be >= 0, got -1"):
        dataclasses.replace(settings, warmup=-1).check()


def test_the_recorded_command_parses_back_to_the_same_settings():
    settings = TrainSettings(
        algo="IQL+IR",
        env_id="MPBMaze-v0",
        seed=5,
        out=Path("runs/x"),
        timesteps=300,
        env_kwargs={"noise": 0.3},
        hyperparams={"batch_size": 4, "learning_rate": 1e-4},
        n_envs=2,
        progress_freq=0,
    )
    argv = settings.argv()
    assert argv[:6] == ["train", "iql_ir", "--env", "MPBMaze-v0", "--timesteps", "300"]
    parsed = from_args(TrainSettings, build_parser().parse_args(argv))
    assert parsed == dataclasses.replace(settings, algo="iql_ir")
    assert settings.command() == " ".join(["sb3-ctd", *argv])


def test_errors_name_the_field_and_the_command_line_shows_its_flag():
    error = SettingsError("{field} must be >= 1, got 0", "n_envs")
    assert str(error) == "n_envs must be >= 1, got 0"
    assert error.render(flag) == "--n-envs must be >= 1, got 0"
    assert SettingsError("bad", "algos").render(flag) == "--algos: bad"
    assert [flag(name) for name in ("env_id", "algo", "eval_freq", "--x")] == [
        "--env",
        "ALGO",
        "--eval-freq",
        "--x",
    ]
    with pytest.raises(SettingsError) as caught:
        TrainSettings(algo="iql", env_id="SPBMaze-v0", seed=0, out=Path("x"), timesteps=0).check()
    assert (caught.value.field, str(caught.value)) == ("timesteps", "timesteps must be >= 1, got 0")


def test_the_experiments_share_the_run_settings_and_take_their_presets_defaults():
    shared = {"episodes", "eval_freq", "eval_episodes", "n_envs", "hyperparams"}
    train_fields = {f.name: f for f in dataclasses.fields(TrainSettings)}
    for f in dataclasses.fields(ExperimentSettings):
        if f.name in shared:  # the same help text and default as the run's
            assert f.metadata["help"] == train_fields[f.name].metadata["help"]
    assert set(setting_names(ExperimentSettings)) >= {"seeds", "out", "quick", "workers", "ray", *shared}
    ctd_args = ctd.build_parser().parse_args([])
    assert (ctd_args.episodes, ctd_args.eval_freq, ctd_args.n_envs, ctd_args.seeds) == (12_000, 20, 8, 4)
    assert ctd_args.out == Path("outputs/ctd") and ctd_args.algos == ctd.PRESET.algorithms()
    ctu_args = ctu.build_parser("ctu", ctu.PRESET).parse_args([])
    assert (ctu_args.eval_freq, ctu_args.baseline_episodes) == (100, 3_000)  # ctu.toml's
    booth_args = booths.build_parser().parse_args([])
    assert booth_args.episodes == 1_000 and booth_args.default_hyperparams == booths.HYPERPARAMS
    # and every job takes them
    options = ["--seeds", "1", "--n-envs", "3", "--eval-freq", "7", "--eval-episodes", "5"]
    (job,) = ctd.jobs_for(ctd.build_parser().parse_args(options), ["iql"])
    (booth_job, *_) = booths.jobs_for(booths.parse_args(options))
    for made in (job, booth_job):
        assert (made.n_envs, made.eval_freq, made.eval_episodes) == (3, 7, 5)


# ---------------------------------------------------------------------------- presets
def test_every_preset_file_loads_and_names_registered_algorithms():
    # reproduce.toml is the plan of `sb3-ctd reproduce`, not an experiment's preset
    assert sorted(p.name for p in files(presets.__name__).iterdir() if p.name.endswith(".toml")) == sorted(
        f"{name}.toml" for name in (*presets.NAMES, "reproduce")
    )
    named_rosters = {roster for spec in registry.ALGORITHMS.values() for roster in spec.experiments}
    rosters = set()
    for name in presets.NAMES:
        preset = presets.load(name)
        assert preset.quick is not None and preset.quick.episodes < preset.defaults["episodes"]
        assert set(preset.defaults) <= set(setting_names(ExperimentSettings))
        if preset.roster is not None:
            rosters.add(preset.roster)
            algorithms = preset.algorithms()
            assert algorithms[: len(preset.lead)] == list(preset.lead)
            assert preset.full_budget <= set(algorithms)
    rosters.add(ctu.GIVEN_PRESET.roster)
    assert ctu.GIVEN_PRESET.full_budget <= set(ctu.GIVEN_PRESET.algorithms())
    assert named_rosters <= rosters == set(registry.ROSTERS)  # every roster an entry names is drawn
    for algorithm in booths.REWARDS.values():  # and takes the hyper-parameters it is given
        check_hyperparameters(algorithm, booths.HYPERPARAMS)
    assert set(booths.REWARD_COLOURS) == set(booths.REWARDS)


def test_the_presets_keep_the_figures_rosters_and_budgets():
    assert ctd.PRESET.algorithms() == ["ctdl", "iql", "iql_ir", "obl", "qmix", "maa2c", "si"]
    assert presets.load("policy_at_booth").algorithms() == [
        "ctdl",
        "iql",
        "iql_ir",
        "obl",
        "obl_ir",
        "qmix",
        "maa2c",
        "si",
    ]
    assert ctu.PRESET.algorithms() == ["ctdul", "iql", "iql_ir", "obl", "qmix", "maa2c", "si"]
    assert ctu.ABLATION_PRESET.algorithms() == ["ctdul", "iql_mi_dial", "obl_dial", "ctdl_iql"]
    assert ctu.GIVEN_PRESET.algorithms() == ["iql", "dial"]
    assert (
        ctd.PRESET.episodes_of("iql", 12_000, 3_000) == 3_000
        and ctd.PRESET.episodes_of("CTDL", 12_000, 3_000) == 12_000
    )
    assert ctu.GIVEN_PRESET.episodes_of("dial", 12_000, 3_000) == 12_000
    assert presets.load("policy_at_booth").defaults == ctd.PRESET.defaults  # the same runs
    assert booths.REWARDS == {"task": "obl", "IR": "obl_ir", "MI": "ctdl"}


def test_a_preset_with_an_unknown_option_or_algorithm_is_refused():
    good = presets.read("ctd")
    with pytest.raises(ValueError, match=r"\[defaults\] has no option episods"):
        presets.from_dict("ctd", {**good, "defaults": {"episods": 3}})
    with pytest.raises(ValueError, match="unknown algorithm 'ctdx'"):
        presets.from_dict("ctd", {**good, "lead": ["ctdx"]})
    with pytest.raises(ValueError, match="not in the ctd roster"):
        presets.from_dict("ctd", {**good, "lead": ["ctdul"]})


# ---------------------------------------------------------------------------- a new algorithm
class ToyIQL(IQL):
    """IQL under another name: a stand-in for an algorithm added to the package."""


@pytest.fixture
def toy():
    spec = registry.AlgorithmSpec(
        ToyIQL, "TOY", description="a toy", colour="#123456", experiments=("ctd", "ctu")
    )
    registry.register_algorithm("toy_iql", spec)
    yield spec
    registry.unregister_algorithm("toy_iql")
    assert "TOY" not in plotting.COLOURS and "toy_iql" not in registry.ALGORITHMS


def test_one_registry_entry_is_trained_by_the_train_command(toy, tmp_path: Path, capsys):
    train = subparser(build_parser(), "train")
    assert "toy_iql  TOY      a toy" in train.format_help()  # listed with the others
    out = tmp_path / "toy"
    argv = ["train", "TOY", "--env", "SPBMaze-v0", "--episodes", "4", "--seed", "0", "--out", str(out)]
    argv += [
        "--n-envs",
        "2",
        "--eval-freq",
        "2",
        "--eval-episodes",
        "2",
        "--hyperparams",
        "learning_starts=20",
    ]
    assert main(argv) == 0
    config = json.loads((out / "config.json").read_text())
    assert (config["run"]["algo"], config["algorithm"]) == ("toy_iql", "ToyIQL")
    assert "trained ToyIQL for 4 episodes" in capsys.readouterr().out


def test_one_registry_entry_joins_the_experiments_it_names_in_its_colour(toy, tmp_path: Path, monkeypatch):
    assert plotting.COLOURS["TOY"] == "#123456"
    assert ctd.build_parser().parse_args([]).algos[-1] == "toy_iql"  # the ctd figure's roster
    assert ctu.PRESET.algorithms()[-1] == "toy_iql" and "toy_iql" not in ctu.ABLATION_PRESET.algorithms()
    figures = []
    save = plotting.save

    def catch(fig, path):
        figures.append(fig)
        return save(fig, path)

    monkeypatch.setattr(plotting, "save", catch)
    out = tmp_path / "ctu"
    quick = ["--quick", "--episodes", "8", "--baseline-episodes", "8", "--seeds", "1", "--eval-episodes", "2"]
    quick += ["--n-envs", "2"]
    # ctu takes only the algorithms of its roster: the toy is in it by its registry entry alone
    assert main(["experiment", "ctu", *quick, "--algos", "TOY", "--out", str(out)]) == 0
    result = json.loads((out / "ctu.json").read_text())
    assert list(result["summary"]) == ["TOY"] and "TOY" in result["curves"]
    assert (out / "toy_iql" / "seed_0" / "eval.csv").exists()
    (fig,) = figures
    lines = [line for ax in fig.axes for line in ax.get_lines() if line.get_label() == "TOY"]
    assert lines and all(line.get_color() == "#123456" for line in lines)
