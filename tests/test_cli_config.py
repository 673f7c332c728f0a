"""Options generated from a configuration dataclass (``lumimvs.cli_config``): names, types, help =
the field's docstring, defaults that keep the configuration's values, bounds refused as usage errors,
presets under explicit options; and that every ``TrainConfig`` field is an option of ``lumimvs train``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Literal

import click
import pytest
from click.testing import CliRunner

from lumimvs.cli_config import (
    ConfigOptions,
    Preset,
    build,
    check_bounds,
    field_docs,
    first_sentence,
    help_text,
    preset_option,
    with_values,
)
from lumimvs.cli_types import POSITIVE, POSITIVE_INT, SHARE, BoundError, FiniteFloat, bounded
from lumimvs.errors import FormatError


@dataclass
class Demo:
    """A configuration to generate options from."""

    steps_joint: int = 300
    """Steps of the joint phase."""

    rate: float = 0.5
    """A share of ``something``, documented
    over two lines."""

    name: str = "x"
    """A name (e.g. ``x``). The help shows only this first sentence."""

    flag: bool = False
    """Switch it on."""

    limit: float | None = None
    """An optional bound."""

    mode: Literal["a", "b"] = "a"
    """A choice."""

    sizes: tuple[int, ...] = (1, 2)
    """Given once per value."""

    pair: tuple[float, float] = (0.0, 1.0)
    """Two values."""

    blob: dict | None = None
    """A nested thing: no option."""

    internal: int = 0
    """Runtime only: excluded."""

    plain: int = field(default=1, metadata={"cli": {"type": click.IntRange(1, 9), "aliases": ["--p"]}})


@dataclass
class Later(Demo):
    """``Demo`` with a field added later."""

    added: int = 7
    """A field added after the command was written."""


PRESETS = {"fast": Preset("a fast one", {"steps_joint": 10, "rate": 0.1, "flag": True})}


def _command(cls=Demo, **kw):
    """A command with ``cls``'s options and ``--preset``; it prints the resulting configuration as JSON."""
    opts = ConfigOptions(cls, exclude=("internal",), overrides={"rate": {"type": SHARE}}, **kw)

    @click.command()
    @preset_option(PRESETS)
    @opts
    def cmd(preset, **params):
        given = opts.take(params)
        assert not params
        d = with_values(dataclasses.asdict(cls()), PRESETS[preset].values if preset else {})
        click.echo(json.dumps({**d, **given}))

    return cmd, opts


def _run(args, cls=Demo):
    cmd, _ = _command(cls)
    return CliRunner().invoke(cmd, args)


def _params(cmd) -> dict[str, click.Option]:
    return {p.opts[0]: p for p in cmd.params}


def test_field_docs_are_read_from_the_source():
    docs = field_docs(Demo)
    assert docs["steps_joint"] == "Steps of the joint phase."
    assert docs["rate"] == "A share of ``something``, documented over two lines."
    assert "plain" not in docs  # no docstring
    assert field_docs(Later)["added"] == "A field added after the command was written."
    assert field_docs(Later)["name"] == field_docs(Demo)["name"]  # inherited


def test_option_names_types_and_help():
    cmd, opts = _command()
    p = _params(cmd)
    assert set(p) == {"--preset", "--steps-joint", "--rate", "--name", "--flag", "--limit", "--mode", "--sizes",
                      "--pair", "--p"}
    assert opts.skipped == ["blob"] and "internal" not in opts.options  # unknown type; excluded
    assert p["--steps-joint"].type is click.INT and p["--steps-joint"].name == "steps_joint"
    assert isinstance(p["--rate"].type, FiniteFloat) and p["--rate"].type.max == 1  # the override's bounds
    assert isinstance(p["--limit"].type, FiniteFloat)  # X | None is X; a float is finite
    assert p["--flag"].secondary_opts == ["--no-flag"]
    assert list(p["--mode"].type.choices) == ["a", "b"]
    assert p["--sizes"].multiple and p["--pair"].nargs == 2
    assert p["--p"].opts == ["--p", "--plain"] and p["--p"].type.max == 9  # metadata: bounds and an alias
    for name, opt in opts.options.items():
        param = p[opt.decls[0].split("/")[0]]
        assert param.help == help_text(field_docs(Demo).get(name, ""))
    assert p["--rate"].help == "A share of something, documented over two lines."
    assert p["--name"].help == "A name (e.g. x)."  # the first sentence


def test_full_help_and_first_sentences():
    _, opts = _command(full_help=True, help_prefix="Demo: ")
    assert opts.options["name"].kwargs["help"] == "Demo: A name (e.g. x). The help shows only this first sentence."
    assert first_sentence("Std of N(1, s) (the paper: 1 %). Copied into it.") == "Std of N(1, s) (the paper: 1 %)."
    assert first_sentence("See ``SamplingConfig.occlusion``. 0 = none. Not here.") == (
        "See ``SamplingConfig.occlusion``. 0 = none.")


def test_unknown_types_can_be_taken_as_strings():
    _, opts = _command(unknown="str")
    assert opts.as_string == ["blob"] and opts.options["blob"].kwargs["type"] is click.STRING


def test_a_new_field_gets_its_option():
    cmd, opts = _command(Later)
    assert "--added" in _params(cmd) and _params(cmd)["--added"].help == "A field added after the command was written."
    assert json.loads(CliRunner().invoke(cmd, ["--added", "8"]).output)["added"] == 8


def test_options_not_given_keep_the_config_and_show_its_default():
    res = _run([])
    assert res.exit_code == 0 and json.loads(res.output) == json.loads(json.dumps(dataclasses.asdict(Demo())))
    cmd, _ = _command()
    p = _params(cmd)
    assert p["--steps-joint"].default is None and p["--steps-joint"].show_default == "300"
    assert p["--limit"].show_default is False  # a None default is not shown
    assert "300" in CliRunner().invoke(cmd, ["--help"]).output


def test_given_values_are_parsed():
    res = _run(["--steps-joint", "5", "--rate", "0.25", "--flag", "--limit", "2", "--mode", "b", "--sizes", "3",
                "--sizes", "4", "--pair", "1", "2", "--p", "3", "--name", "y"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.output)
    assert (d["steps_joint"], d["rate"], d["flag"], d["limit"], d["mode"], d["sizes"], d["pair"], d["plain"], d["name"]) == (
        5, 0.25, True, 2.0, "b", [3, 4], [1.0, 2.0], 3, "y")


@pytest.mark.parametrize("args, option", [
    (["--rate", "2"], "--rate"), (["--rate", "nan"], "--rate"), (["--limit", "inf"], "--limit"),
    (["--steps-joint", "x"], "--steps-joint"), (["--mode", "c"], "--mode"), (["--p", "0"], "--p"),
    (["--blob", "{}"], "--blob"), (["--internal", "1"], "--internal"), (["--preset", "slow"], "--preset"),
])
def test_bad_values_are_usage_errors(args, option):
    res = _run(args)
    assert res.exit_code == 2 and "Usage:" in res.output and option in res.output


def test_explicit_options_override_the_preset():
    d = json.loads(_run(["--preset", "fast"]).output)
    assert (d["steps_joint"], d["rate"], d["flag"]) == (10, 0.1, True)
    d = json.loads(_run(["--preset", "fast", "--rate", "0.2", "--no-flag"]).output)
    assert (d["steps_joint"], d["rate"], d["flag"]) == (10, 0.2, False)
    assert "fast: a fast one" in _run(["--help"]).output


def test_with_values_merges_nested_dicts():
    assert with_values({"a": 1, "net": {"x": 1, "y": 2}, "n": None}, {"net": {"y": 3}, "n": {"z": 1}}) == {
        "a": 1, "net": {"x": 1, "y": 3}, "n": {"z": 1}}


# ---------------------------------------------------------------------- lumimvs train
def _train_command():
    from lumimvs.cli import cli

    return cli.commands["train"]


def test_every_train_config_field_is_an_option_with_its_docstring():
    from lumimvs.train.commands import TRAIN, TRAIN_EXCLUDE
    from lumimvs.train.config import TrainConfig

    assert TRAIN.skipped == [] and TRAIN.as_string == [], (
        "TrainConfig fields of a type with no option: give the field a type (cli_types.bounded) or exclude it (TRAIN_EXCLUDE)")
    params = {p.name: p for p in _train_command().params}
    docs = field_docs(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        if f.name in TRAIN_EXCLUDE:
            continue
        assert f.name in docs, f"TrainConfig.{f.name} has no docstring (it is the option's help)"
        assert f.name in params, f"TrainConfig.{f.name} has no option"
        assert params[f.name].help == help_text(docs[f.name])


def test_train_keeps_its_older_option_names():
    names = {o for p in _train_command().params for o in [*p.opts, *p.secondary_opts]}
    assert names >= {"--rig", "--out", "--steps", "--steps-sensitive", "--steps-insensitive", "--steps-joint", "--k",
                     "--lr", "--lam", "--m-sensitive", "--m-insensitive", "--branch", "--occlusion", "--metal-share",
                     "--max-pair-angle", "--cluster-size", "--cluster-radius", "--noise", "--full-well", "--read-noise",
                     "--headroom", "--relative-noise", "--gain-noise", "--outlier-share", "--outlier-kind",
                     "--outlier-scale", "--led-gain", "--view-gain", "--interreflection", "--interreflection-strength",
                     "--init", "--freeze-patterns", "--seed", "--device", "--threads", "--checkpoint-every",
                     "--log-every", "--eval-batches", "--resume", "--overwrite", "--stop-at", "--ddp", "--quiet",
                     "--preset"}


@pytest.mark.parametrize("command", ["train", "evaluate-model"])
def test_no_option_name_or_argument_is_used_twice(command):
    from lumimvs.cli import cli

    params = cli.commands[command].params
    names = [o for p in params for o in [*p.opts, *p.secondary_opts]]
    assert len(names) == len(set(names))
    assert len({p.name for p in params}) == len(params)


# ---------------------------------------------------------------------- bounds declared once, on the field
@dataclass
class Bounded:
    """A configuration whose fields state their bounds; its own check is ``check_bounds``."""

    count: int = bounded(3, click.IntRange(1, 9))
    """How many."""

    share: float = bounded(0.5, SHARE)
    """A share."""

    radius: float | None = bounded(None, POSITIVE)
    """An optional radius."""

    sizes: tuple[int, ...] = bounded((1, 2), POSITIVE_INT)
    """Sizes."""

    kind: str = bounded("a", click.Choice(["a", "b"]))
    """A kind."""

    def __post_init__(self):
        check_bounds(self)


def _bounded_command():
    opts = ConfigOptions(Bounded)

    @click.command()
    @opts
    def cmd(**params):
        click.echo(json.dumps(dataclasses.asdict(build(Bounded, opts.take(params)))))

    return cmd


@pytest.mark.parametrize("args, option, reason", [
    (["--count", "10"], "--count", "10 is not in the range 1<=x<=9."),
    (["--share", "1.5"], "--share", "1.5 is not in the range 0<=x<=1."),
    (["--radius", "0"], "--radius", "0.0 is not in the range x>0."),
    (["--sizes", "0"], "--sizes", "0 is not in the range x>=1."),
    (["--kind", "c"], "--kind", "'c' is not one of 'a', 'b'."),
])
def test_a_bound_in_the_metadata_is_a_usage_error_on_the_command_line(args, option, reason):
    res = CliRunner().invoke(_bounded_command(), args)
    assert res.exit_code == 2 and option in res.output and reason in res.output


@pytest.mark.parametrize("kw, field_name, shown", [
    (dict(count=10), "count", "10"), (dict(count=0), "count", "0"), (dict(count=2.0), "count", "2.0"),
    (dict(share=float("nan")), "share", "nan"), (dict(radius=-1.0), "radius", "-1.0"), (dict(sizes=(1, 0)), "sizes", "0"),
    (dict(kind="c"), "kind", "'c'"), (dict(count=True), "count", "True"),
])
def test_the_same_bound_refuses_the_config_built_directly(kw, field_name, shown):
    with pytest.raises(ValueError, match=f"Bounded: field '{field_name}': .*{shown}") as e:
        Bounded(**kw)
    assert isinstance(e.value, BoundError) and isinstance(e.value, FormatError) and e.value.field == field_name


def test_values_within_the_bounds_pass_and_the_help_shows_the_range():
    assert Bounded(count=9, share=0, radius=None, sizes=[3], kind="b").count == 9  # None where the field allows it
    res = CliRunner().invoke(_bounded_command(), ["--count", "9", "--radius", "2"])
    assert res.exit_code == 0 and json.loads(res.output)["count"] == 9
    help_text_ = " ".join(CliRunner().invoke(_bounded_command(), ["--help"]).output.split())
    assert "1<=x<=9" in help_text_ and "0<=x<=1" in help_text_ and "x>0" in help_text_


def _option_sets():
    from lumimvs.capture.commands import SIMULATE
    from lumimvs.datasets.commands import DILIGENT_PATCHMATCH, DILIGENT_RECONSTRUCT, DILIGENT_TRAIN
    from lumimvs.evaluate.commands import FEATURES as RECONSTRUCT_FEATURES
    from lumimvs.evaluate.commands import PATCHMATCH
    from lumimvs.features.commands import FEATURES
    from lumimvs.train.commands import NETWORK, NOISE, TRAIN

    return [TRAIN, NETWORK, NOISE, FEATURES, RECONSTRUCT_FEATURES, PATCHMATCH, SIMULATE, DILIGENT_TRAIN,
            DILIGENT_RECONSTRUCT, DILIGENT_PATCHMATCH]


def test_every_bounded_field_s_option_has_the_field_s_bounds():
    from lumimvs.datasets.commands import DILIGENT_PATCHMATCH

    checked = 0
    for opts in _option_sets():
        for f in dataclasses.fields(opts.cls):
            kind = f.metadata.get("cli", {}).get("type")
            if kind is None or f.name not in opts.options:
                continue
            if opts is DILIGENT_PATCHMATCH and f.name == "num_iterations":
                continue  # stricter than the field: diligent reconstruct runs at least one iteration
            assert opts.options[f.name].kwargs["type"] is kind, f"{opts.cls.__name__}.{f.name}"
            checked += 1
    assert checked > 60


def test_the_configs_refuse_what_their_options_refuse():
    from lumimvs.model.sensor_noise import SensorNoiseConfig
    from lumimvs.mvs.config import PatchMatchConfig
    from lumimvs.train.commands import SAMPLER
    from lumimvs.train.config import TrainConfig

    # SamplingConfig's options take TrainConfig's fields' bounds: the training distribution's settings
    assert SAMPLER.options["occlusion"].kwargs["type"] is TrainConfig.__dataclass_fields__["occlusion"].metadata["cli"]["type"]
    with pytest.raises(ValueError, match=r"<train config>: field 'k': 1 is not in the range x>=2"):
        TrainConfig(k=1).validate()
    with pytest.raises(ValueError, match=r"PatchMatchConfig: field 'window_radius': 33 is not in the range 0<=x<=32"):
        PatchMatchConfig(window_radius=33)
    with pytest.raises(ValueError, match=r"field 'outlier_dof': 2 is not in the range x>=3"):
        SensorNoiseConfig(outlier_dof=2)
    help_text_ = " ".join(_train_command().get_help(click.Context(_train_command())).split())
    assert "--k INTEGER RANGE" in help_text_ and "x>=2" in help_text_
