"""The options generated from the config dataclasses (``lumimvs.cli_config``) build the configs the
hand-written options built: ``reconstruct``, ``features``, ``simulate`` and ``diligent``.

The expected configs were recorded from the hand-written options (each stage's ``run`` stubbed to
keep its config) before the commands were switched; each is written as its difference from the
config's defaults. Bad values are refused as before: exit code 2 with a usage message naming the
option, before any stage runs.
"""

from __future__ import annotations

import dataclasses
import json
import types
from pathlib import Path

import pytest
from click.testing import CliRunner

from lumimvs.cli import main


def _diff(d: dict, ref: dict, prefix: str = "") -> dict:
    """The entries of ``d`` that differ from ``ref``, a sub-config's as ``"patchmatch.window_radius"``."""
    out = {}
    for key, val in d.items():
        old = ref.get(key)
        if isinstance(val, dict) and isinstance(old, dict):
            out.update(_diff(val, old, f"{prefix}{key}."))
        elif val != old or key not in ref:
            out[prefix + key] = val
    return out


def _apply(ref: dict, diff: dict) -> dict:
    """``ref`` (a config as a dict) with ``diff`` (``_diff``'s form) on top."""
    out = json.loads(json.dumps(ref))
    for path, val in diff.items():
        *parents, key = path.split(".")
        d = out
        for p in parents:
            d = d[p]
        d[key] = val
    return out


def _jsonable(d: dict) -> dict:
    """Tuples as lists, as a config.json holds them."""
    return json.loads(json.dumps(d))


@pytest.fixture
def got(monkeypatch, tmp_path):
    """Every stage's ``run`` stubbed: ``got["cfg"]`` the config it was given (a dict), ``got["kw"]``
    its other arguments."""
    import lumimvs.adapt as adapt
    import lumimvs.capture.simulate as simulate
    import lumimvs.datasets.diligent_synth as synth
    import lumimvs.datasets.diligent_train as dtrain
    import lumimvs.datasets.reconstruct as drec
    import lumimvs.executors as executors
    import lumimvs.features.transform as transform
    import lumimvs.pipeline as pipeline

    rec: dict = {}

    def keep(cfg, **kw):
        rec.update(cfg=_jsonable(cfg.to_dict() if hasattr(cfg, "to_dict") else dataclasses.asdict(cfg)), kw=kw)

    def fake_pipeline(cfg, capture, out, overwrite=False, features_from=None):
        keep(cfg, overwrite=overwrite, **({} if features_from is None else {"features_from": str(features_from)}))
        return Path(out) / "points.ply"

    def fake_adapt(capture, out, cfg, adapt_cfg, overwrite=False):
        keep(cfg, overwrite=overwrite, rounds=adapt_cfg.rounds)
        return types.SimpleNamespace(warnings=[], points=Path(out) / "adapt" / "points.ply", seconds=1.0)

    def fake_features(cfg, capture, out, overwrite=False):
        keep(cfg, overwrite=overwrite)
        path = tmp_path / "features"
        path.mkdir(exist_ok=True)
        (path / "config.json").write_text("{}")
        return path

    def fake_simulate(cfg, out, overwrite=False):
        keep(cfg, overwrite=overwrite)
        return Path(out)

    def fake_dtrain(cfg, out, resume=False, overwrite=False, progress=True):
        keep(cfg, resume=resume, overwrite=overwrite, progress=progress)
        return Path(out)

    def fake_drec(cfg, root, name, out, overwrite=False, progress=True):
        keep(cfg, root=str(root), name=name, overwrite=overwrite, progress=progress)
        Path(out).mkdir(parents=True, exist_ok=True)
        (Path(out) / "reconstruct.json").write_text(json.dumps(
            {"points": 1, "timings": {"features_s": 0.0, "patchmatch_s": 0.0, "fusion_s": 0.0}}))
        return Path(out) / "points.ply"

    def fake_synth(out, name, cfg, overwrite=False, progress=True, stats=None):
        keep(cfg, name=name, overwrite=overwrite, progress=progress)
        stats.update(scene="s", seconds=0.0)
        return Path(out)

    real_executor = executors.get_executor

    def fake_executor(name, address=None, threads=None):
        rec["executor"] = (name, address, threads)
        return real_executor("serial", None, threads)

    monkeypatch.setattr(pipeline, "run", fake_pipeline)
    monkeypatch.setattr(adapt, "adapt", fake_adapt)
    monkeypatch.setattr(transform, "run", fake_features)
    monkeypatch.setattr(simulate, "run", fake_simulate)
    monkeypatch.setattr(dtrain, "run", fake_dtrain)
    monkeypatch.setattr(drec, "reconstruct", fake_drec)
    monkeypatch.setattr(synth, "write_object", fake_synth)
    monkeypatch.setattr(executors, "get_executor", fake_executor)
    return rec


# ---------------------------------------------------------------------- the recorded configs
# (argv, the config's difference from its defaults, the stage's other arguments[, the executor's arguments])
RECONSTRUCT = [
    ([], {}, {'overwrite': False}, ('serial', None, None)),
    (['--window-radius', '3', '--window-step', '1', '--iterations', '2', '--source-views', '4', '--top-k-views', '2',
      '--view-selection', 'pixel', '--cost-truncation', '0.6', '--mean-sigma', '0.25', '--geom-iterations', '1',
      '--no-geom'],
     {'patchmatch.window_radius': 3, 'patchmatch.window_step': 1, 'patchmatch.mean_sigma': 0.25,
      'patchmatch.num_iterations': 2, 'patchmatch.geom_consistency': False, 'patchmatch.geom_num_iterations': 1,
      'patchmatch.num_source_views': 4, 'patchmatch.top_k_views': 2, 'patchmatch.view_selection': 'pixel',
      'patchmatch.cost_truncation': 0.6},
     {'overwrite': False},
     ('serial', None, None)),
    (['--method', 'fullon', '--model', 'm', '--device', 'cpu', '--pca', '3', '--measurement-blur', '1.5'],
     {'features.method': 'fullon', 'features.model': 'm', 'features.pca_components': 3, 'features.device': 'cpu',
      'features.measurement_blur': 1.5},
     {'overwrite': False},
     ('serial', None, None)),
    # since the default became 'auto' (recorded when it was 0): 'auto' is the default, 0 a change
    (['--measurement-blur', 'auto'], {}, {'overwrite': False}, ('serial', None, None)),
    (['--measurement-blur', 'AUTO'], {}, {'overwrite': False}, ('serial', None, None)),
    (['--measurement-blur', '0'], {'features.measurement_blur': 0.0}, {'overwrite': False}, ('serial', None, None)),
    (['--method', 'oracle', '--iterations', '0', '--geom-iterations', '0', '--window-radius', '0'],
     {'features.method': 'oracle', 'patchmatch.window_radius': 0, 'patchmatch.num_iterations': 0,
      'patchmatch.geom_num_iterations': 0},
     {'overwrite': False},
     ('serial', None, None)),
    (['--mean-sigma', '0', '--window-radius', '32', '--window-step', '16', '--iterations', '1000', '--source-views', '359'],
     {'patchmatch.window_radius': 32, 'patchmatch.window_step': 16, 'patchmatch.mean_sigma': 0.0,
      'patchmatch.num_iterations': 1000, 'patchmatch.num_source_views': 359},
     {'overwrite': False},
     ('serial', None, None)),
    (['--adapt'], {}, {'overwrite': False, 'rounds': 1}, ('serial', None, None)),
    (['--features-from', 'r0', '--patchmatch-seed', '2'], {'patchmatch.seed': 2},
     {'overwrite': False, 'features_from': 'r0'}, ('serial', None, None)),
    (['--adapt', '3', '--overwrite'], {}, {'overwrite': True, 'rounds': 3}, ('serial', None, None)),
    (['--adapt', '--iterations', '2'],
     {'patchmatch.num_iterations': 2},
     {'overwrite': False, 'rounds': 1},
     ('serial', None, None)),
    (['--overwrite', '--executor', 'serial', '--task-threads', '2'], {}, {'overwrite': True}, ('serial', None, 2)),
    (['--executor', 'ray', '--address', 'auto', '--task-threads', '4'], {}, {'overwrite': False}, ('ray', 'auto', 4)),
    (['--view-selection', 'hypothesis', '--top-k-views', '6'],
     {'patchmatch.top_k_views': 6},
     {'overwrite': False},
     ('serial', None, None)),
    (['--iterations', '3', '--geom-iterations', '2'],
     {'patchmatch.num_iterations': 3, 'patchmatch.geom_num_iterations': 2},
     {'overwrite': False},
     ('serial', None, None)),
    (['--method', 'albedo-normal', '--model', 'default'],
     {'features.method': 'albedo-normal', 'features.model': 'default'},
     {'overwrite': False},
     ('serial', None, None)),
]

RECONSTRUCT_REFUSED = [  # (argv, option, the reason click gives)
    (['--features-from', 'r0', '--adapt'], '', '--features-from does not combine with --adapt'),
    (['--window-radius', '-1'], '--window-radius', '-1 is not in the range 0<=x<=32.'),
    (['--window-radius', '33'], '--window-radius', '33 is not in the range 0<=x<=32.'),
    (['--window-step', '0'], '--window-step', '0 is not in the range 1<=x<=16.'),
    (['--window-step', '17'], '--window-step', '17 is not in the range 1<=x<=16.'),
    (['--iterations', '-2'], '--iterations', '-2 is not in the range 0<=x<=1000.'),
    (['--iterations', '1001'], '--iterations', '1001 is not in the range 0<=x<=1000.'),
    (['--iterations', 'x'], '--iterations', "'x' is not a valid integer range."),
    (['--source-views', '0'], '--source-views', '0 is not in the range 1<=x<=359.'),
    (['--source-views', '360'], '--source-views', '360 is not in the range 1<=x<=359.'),
    (['--top-k-views', '0'], '--top-k-views', '0 is not in the range x>=1.'),
    (['--view-selection', 'best'], '--view-selection', "'best' is not one of 'hypothesis', 'pixel'."),
    (['--cost-truncation', '0'], '--cost-truncation', '0.0 is not in the range x>0.'),
    (['--cost-truncation', 'inf'], '--cost-truncation', "'inf' is not a finite number."),
    (['--mean-sigma', '-1'], '--mean-sigma', '-1.0 is not in the range x>=0.'),
    (['--mean-sigma', 'nan'], '--mean-sigma', "'nan' is not a finite number."),
    (['--geom-iterations', '-1'], '--geom-iterations', '-1 is not in the range 0<=x<=1000.'),
    (['--geom-iterations', '1001'], '--geom-iterations', '1001 is not in the range 0<=x<=1000.'),
    (['--method', 'nope'], '--method', "'nope' is not one of 'features'"),
    (['--pca', '0'], '--pca', '0 is not in the range 1<=x<=1024.'),
    (['--pca', '1025'], '--pca', '1025 is not in the range 1<=x<=1024.'),
    (['--measurement-blur', '-1'], '--measurement-blur', '-1.0 is not in the range x>=0.'),
    (['--measurement-blur', 'nan'], '--measurement-blur', "'nan' is not a finite number."),
    (['--measurement-blur', 'x'], '--measurement-blur', "'x' is not a valid float."),
    (['--device', 'tpu'], '--device', "'tpu' is not one of 'auto', 'cpu', 'cuda'."),
    (['--adapt', '0'], '--adapt', '0 is not in the range 1<=x<=20.'),
    (['--adapt', '21'], '--adapt', '21 is not in the range 1<=x<=20.'),
    (['--task-threads', '0'], '--task-threads', '0 is not in the range 1<=x<=1024.'),
    (['--executor', 'dask'], '--executor', "'dask' is not one of 'serial', 'ray'."),
    (['--no-geom', 'x'], '', 'Got unexpected extra argument (x)'),
]

FEATURES = [
    ([], {}, {'overwrite': False}),
    (['--method', 'fullon', '--model', 'm', '--pca', '3', '--measurement-blur', '2', '--batch', '100', '--device', 'cpu',
      '--mask-saturated', '--overwrite'],
     {'method': 'fullon', 'model': 'm', 'pca_components': 3, 'batch': 100, 'device': 'cpu', 'measurement_blur': 2.0,
      'mask_saturated': True},
     {'overwrite': True}),
    (['--measurement-blur', 'auto'], {}, {'overwrite': False}),  # the default since it was recorded
    (['--measurement-blur', '0'], {'measurement_blur': 0.0}, {'overwrite': False}),
    (['--method', 'oracle', '--batch', '1', '--pca', '1024'],
     {'method': 'oracle', 'pca_components': 1024, 'batch': 1},
     {'overwrite': False}),
    (['--model', 'default', '--device', 'cuda'], {'model': 'default', 'device': 'cuda'}, {'overwrite': False}),
]

FEATURES_REFUSED = [  # (argv, option, the reason click gives)
    (['--pca', '0'], '--pca', '0 is not in the range 1<=x<=1024.'),
    (['--batch', '-5'], '--batch', '-5 is not in the range 1<=x<=16777216.'),
    (['--batch', '0'], '--batch', '0 is not in the range 1<=x<=16777216.'),
    (['--batch', '16777217'], '--batch', '16777217 is not in the range 1<=x<=16777216.'),
    (['--measurement-blur', 'nan'], '--measurement-blur', "'nan' is not a finite number."),
    (['--measurement-blur', '-0.5'], '--measurement-blur', '-0.5 is not in the range x>=0.'),
    (['--method', 'nope'], '--method', "'nope' is not one of 'features'"),
    (['--device', 'x'], '--device', "'x' is not one of 'auto', 'cpu', 'cuda'."),
    (['--mask-saturated', '1'], '', 'Got unexpected extra argument (1)'),
]

SIMULATE = [
    ([], {'patterns': ['fullon', 'faces']}, {'overwrite': False}),
    (['--scene', 'concave-bowl', '--rig', 'lightstage-lite', '--model', 'm', '--views', '6', '--scale', '0.5',
      '--file-type', 'tiff', '--bit-depth', '8', '--no-noise', '--no-shadows', '--supersample', '3', '--supersample-all',
      '--seed', '4', '--pattern-file', 'p.npy', '--patterns', 'fullon,matrix', '--overwrite'],
     {'scene': 'concave-bowl', 'rig': 'lightstage-lite', 'scale': 0.5, 'views': 6, 'patterns': ['fullon', 'matrix'],
      'model': 'm', 'pattern_file': 'p.npy', 'file_type': 'tiff', 'bit_depth': 8, 'noise': False, 'shadows': False,
      'supersample': 3, 'supersample_all': True, 'seed': 4},
     {'overwrite': True}),
    (['--exact-shadows'], {'patterns': ['fullon', 'faces'], 'shadow_cell_mm': 0.0}, {'overwrite': False}),
    (['--model', 'm'], {'model': 'm'}, {'overwrite': False}),
    (['--patterns', 'faces'], {'patterns': ['faces']}, {'overwrite': False}),
    (['--quick'], {'scale': 0.03125, 'views': 4, 'patterns': ['fullon', 'faces'], 'spp': 16}, {'overwrite': False}),
    (['--quick', '--renderer', 'mitsuba'],
     {'views': 4, 'patterns': ['fullon', 'faces'], 'renderer': 'mitsuba', 'spp': 16},
     {'overwrite': False}),
    (['--quick', '--views', '8', '--scale', '0.25', '--spp', '32'],
     {'scale': 0.25, 'views': 8, 'patterns': ['fullon', 'faces'], 'spp': 32},
     {'overwrite': False}),
    (['--quick', '--renderer', 'mitsuba', '--scale', '0.5'],
     {'scale': 0.5, 'views': 4, 'patterns': ['fullon', 'faces'], 'renderer': 'mitsuba', 'spp': 16},
     {'overwrite': False}),
    (['--quick', '--views', '24'],
     {'scale': 0.03125, 'views': 24, 'patterns': ['fullon', 'faces'], 'spp': 16},
     {'overwrite': False}),
    (['--renderer', 'mitsuba', '--spp', '8', '--max-depth', '3'],
     {'patterns': ['fullon', 'faces'], 'renderer': 'mitsuba', 'spp': 8, 'max_depth': 3},
     {'overwrite': False}),
    (['--bit-depth', '16', '--file-type', 'png', '--scale', '1'],
     {'scale': 1.0, 'patterns': ['fullon', 'faces']},
     {'overwrite': False}),
    (['--views', '2', '--supersample', '1'],
     {'views': 2, 'patterns': ['fullon', 'faces'], 'supersample': 1},
     {'overwrite': False}),
    (['--views', '360', '--supersample', '16'],
     {'views': 360, 'patterns': ['fullon', 'faces'], 'supersample': 16},
     {'overwrite': False}),
]

SIMULATE_REFUSED = [  # (argv, option, the reason click gives)
    (['--scale', '0'], '--scale', '0.0 is not in the range 0<x<=1.'),
    (['--scale', 'nan'], '--scale', "'nan' is not a finite number."),
    (['--scale', '1.5'], '--scale', '1.5 is not in the range 0<x<=1.'),
    (['--views', '1'], '--views', '1 is not in the range 2<=x<=360.'),
    (['--views', '0'], '--views', '0 is not in the range 2<=x<=360.'),
    (['--views', '361'], '--views', '361 is not in the range 2<=x<=360.'),
    (['--supersample', '0'], '--supersample', '0 is not in the range 1<=x<=16.'),
    (['--supersample', '17'], '--supersample', '17 is not in the range 1<=x<=16.'),
    (['--seed', '-1'], '--seed', '-1 is not in the range x>=0.'),
    (['--file-type', 'jpg'], '--file-type', "'jpg' is not one of 'png', 'tiff'."),
    (['--bit-depth', '12'], '--bit-depth', "'12' is not one of '8', '16'."),
    (['--spp', '0'], '--spp', '0 is not in the range x>=1.'),
    (['--max-depth', '1'], '--max-depth', '1 is not in the range x>=2.'),
    (['--renderer', 'x'], '--renderer', "'x' is not one of 'lumimvs', 'mitsuba'."),
    (['--no-noise', 'x'], '', 'Got unexpected extra argument (x)'),
]

DILIGENT_TRAIN = [
    ([], {'root': 'r'}, {'resume': False, 'overwrite': False, 'progress': True}),
    (['--steps', '1000', '--lights', '12', '--k', '10', '--noise', '0.01', '--seed', '3', '--device', 'cpu', '--threads',
      '2', '--checkpoint-every', '10', '--log-every', '5', '--eval-batches', '3', '--resume', '--quiet'],
     {'root': 'r', 'lights': 12, 'steps_sensitive': 200, 'steps_insensitive': 200, 'steps_joint': 600, 'k': 10,
      'noise_sigma': 0.01, 'seed': 3, 'checkpoint_every': 10, 'log_every': 5, 'eval_batches': 3, 'device': 'cpu',
      'threads': 2},
     {'resume': True, 'overwrite': False, 'progress': False}),
    (['--steps', '5', '--overwrite'],
     {'root': 'r', 'steps_sensitive': 1, 'steps_insensitive': 1, 'steps_joint': 3},
     {'resume': False, 'overwrite': True, 'progress': True}),
    (['--noise', '0', '--lights', '1', '--k', '2'],
     {'root': 'r', 'lights': 1, 'k': 2, 'noise_sigma': 0.0},
     {'resume': False, 'overwrite': False, 'progress': True}),
]

DILIGENT_TRAIN_REFUSED = [  # (argv, option, the reason click gives)
    (['--noise', 'nan'], '--noise', "'nan' is not a finite number."),
    (['--noise', '1'], '--noise', '1.0 is not in the range 0<=x<1.'),
    (['--noise', '-0.1'], '--noise', '-0.1 is not in the range 0<=x<1.'),
    (['--lights', '0'], '--lights', '0 is not in the range 1<=x<=96.'),
    (['--lights', '97'], '--lights', '97 is not in the range 1<=x<=96.'),
    (['--k', '1'], '--k', '1 is not in the range x>=2.'),
    (['--steps', '0'], '--steps', '0 is not in the range x>=1.'),
    (['--seed', '-1'], '--seed', '-1 is not in the range x>=0.'),
    (['--threads', '0'], '--threads', '0 is not in the range x>=1.'),
    (['--checkpoint-every', '0'], '--checkpoint-every', '0 is not in the range x>=1.'),
    (['--log-every', '0'], '--log-every', '0 is not in the range x>=1.'),
    (['--eval-batches', '1'], '--eval-batches', '1 is not in the range x>=2.'),
    (['--resume', '--overwrite'], '', 'give either --resume or --overwrite, not both'),
]

DILIGENT_RECONSTRUCT = [
    ([], {}, {'root': 'r', 'name': 'bear', 'overwrite': False, 'progress': True}),
    (['--method', 'mean-photo', '--model', 'm', '--pca', '3', '--no-brightness-match', '--window-radius', '3',
      '--iterations', '2', '--source-views', '6', '--top-k', '3', '--min-pixels', '4', '--device', 'cpu', '--overwrite',
      '--quiet'],
     {'method': 'mean-photo', 'model': 'm', 'pca_components': 3, 'device': 'cpu', 'match_brightness': False,
      'patchmatch.window_radius': 3, 'patchmatch.num_iterations': 2, 'patchmatch.num_source_views': 6,
      'patchmatch.top_k_views': 3, 'fusion.min_num_pixels': 4},
     {'root': 'r', 'name': 'bear', 'overwrite': True, 'progress': False}),
    (['--window-radius', '0', '--iterations', '1'],
     {'patchmatch.window_radius': 0, 'patchmatch.num_iterations': 1},
     {'root': 'r', 'name': 'bear', 'overwrite': False, 'progress': True}),
]

DILIGENT_RECONSTRUCT_REFUSED = [  # (argv, option, the reason click gives)
    (['--iterations', '0'], '--iterations', '0 is not in the range 1<=x<=1000.'),
    (['--pca', '0'], '--pca', '0 is not in the range 1<=x<=1024.'),
    (['--method', 'fullon'], '--method', "'fullon' is not one of 'features', 'mean-photo'."),
    (['--top-k', '0'], '--top-k', '0 is not in the range x>=1.'),
    (['--window-radius', '33'], '--window-radius', '33 is not in the range 0<=x<=32.'),
    (['--source-views', '0'], '--source-views', '0 is not in the range 1<=x<=359.'),
    (['--min-pixels', '0'], '--min-pixels', '0 is not in the range x>=1.'),
]

DILIGENT_SYNTH = [
    ([], {}, {'name': 'bear', 'overwrite': False, 'progress': True}),
    (['--scene', 'concave-bowl', '--size', '64', '48', '--views', '4', '--no-noise', '--seed', '2', '--overwrite',
      '--quiet'],
     {'scene': 'concave-bowl', 'width': 64, 'height': 48, 'views': 4, 'noise': False, 'seed': 2},
     {'name': 'bear', 'overwrite': True, 'progress': False}),
]

DILIGENT_SYNTH_REFUSED = [  # (argv, option, the reason click gives)
    (['--size', '4', '4'], '--size', '4 is not in the range x>=8.'),
    (['--views', '1'], '--views', '1 is not in the range 2<=x<=99.'),
    (['--views', '100'], '--views', '100 is not in the range 2<=x<=99.'),
    (['--seed', '-1'], '--seed', '-1 is not in the range x>=0.'),
]


def _defaults(cls_path: str) -> dict:
    """The default config of ``module:Class`` as the stage's stub records it."""
    import importlib

    module, name = cls_path.split(":")
    cfg = getattr(importlib.import_module(module), name)()
    return _jsonable(cfg.to_dict() if hasattr(cfg, "to_dict") else dataclasses.asdict(cfg))


def _ids(rows):
    return [" ".join(r[0]) or "none" for r in rows]


def _check_refused(argv, option, reason, got, capsys):
    """``argv`` exits with 2 and a usage message naming ``option`` and ``reason``, before any stage ran."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Usage:" in err and (not option or f"'{option}'" in err) and reason in err, err
    assert "cfg" not in got


# ---------------------------------------------------------------------- reconstruct
@pytest.mark.parametrize("argv, diff, kw, executor", RECONSTRUCT, ids=_ids(RECONSTRUCT))
def test_reconstruct_builds_the_config_it_built(argv, diff, kw, executor, got, tmp_path):
    assert main(["reconstruct", "cap", "--out", str(tmp_path / "rec"), *argv]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.pipeline:ReconstructConfig"), diff)
    assert got["kw"] == kw and got["executor"] == executor


@pytest.mark.parametrize("argv, option, reason", RECONSTRUCT_REFUSED, ids=_ids(RECONSTRUCT_REFUSED))
def test_reconstruct_refuses_what_it_refused(argv, option, reason, got, tmp_path, capsys):
    _check_refused(["reconstruct", "cap", "--out", str(tmp_path / "rec"), *argv], option, reason, got, capsys)


# ---------------------------------------------------------------------- features
@pytest.mark.parametrize("argv, diff, kw", FEATURES, ids=_ids(FEATURES))
def test_features_builds_the_config_it_built(argv, diff, kw, got, tmp_path):
    assert main(["features", "cap", "--out", str(tmp_path / "rec"), *argv]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.features.transform:FeatureConfig"), diff)
    assert got["kw"] == kw


@pytest.mark.parametrize("argv, option, reason", FEATURES_REFUSED, ids=_ids(FEATURES_REFUSED))
def test_features_refuses_what_it_refused(argv, option, reason, got, tmp_path, capsys):
    _check_refused(["features", "cap", "--out", str(tmp_path / "rec"), *argv], option, reason, got, capsys)


# ---------------------------------------------------------------------- simulate
@pytest.mark.parametrize("argv, diff, kw", SIMULATE, ids=_ids(SIMULATE))
def test_simulate_builds_the_config_it_built(argv, diff, kw, got, tmp_path):
    assert main(["simulate", "--out", str(tmp_path / "cap"), *argv]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.capture.simulate:SimulateConfig"), diff)
    assert got["kw"] == kw


@pytest.mark.parametrize("argv, option, reason", SIMULATE_REFUSED, ids=_ids(SIMULATE_REFUSED))
def test_simulate_refuses_what_it_refused(argv, option, reason, got, tmp_path, capsys):
    _check_refused(["simulate", "--out", str(tmp_path / "cap"), *argv], option, reason, got, capsys)


def test_simulate_needs_out_and_lists_scenes_without_it(got, capsys):
    assert main(["simulate"]) == 2 and "--out is required" in capsys.readouterr().err
    assert main(["simulate", "--list-scenes"]) == 0 and "glossy-blob" in capsys.readouterr().out
    assert "cfg" not in got


# ---------------------------------------------------------------------- diligent
_DILIGENT = {
    "train": (["diligent", "train", "--root", "r", "--object", "bear", "--out"],
              "lumimvs.datasets.diligent_train:DiligentTrainConfig", DILIGENT_TRAIN, DILIGENT_TRAIN_REFUSED),
    "reconstruct": (["diligent", "reconstruct", "--root", "r", "--object", "bear", "--out"],
                    "lumimvs.datasets.reconstruct:DiligentReconstructConfig", DILIGENT_RECONSTRUCT,
                    DILIGENT_RECONSTRUCT_REFUSED),
    "synth": (["diligent", "synth", "--object", "bear", "--out"], "lumimvs.datasets.diligent_synth:SynthConfig",
              DILIGENT_SYNTH, DILIGENT_SYNTH_REFUSED),
}


@pytest.mark.parametrize("command, argv, diff, kw", [(c, *r) for c, v in _DILIGENT.items() for r in v[2]],
                         ids=[f"{c} {' '.join(r[0]) or 'none'}" for c, v in _DILIGENT.items() for r in v[2]])
def test_diligent_builds_the_config_it_built(command, argv, diff, kw, got, tmp_path):
    prefix, cls, *_ = _DILIGENT[command]
    assert main([*prefix, str(tmp_path / "out"), *argv]) == 0
    assert got["cfg"] == _apply(_defaults(cls), diff)
    assert got["kw"] == kw


@pytest.mark.parametrize("command, argv, option, reason", [(c, *r) for c, v in _DILIGENT.items() for r in v[3]],
                         ids=[f"{c} {' '.join(r[0])}" for c, v in _DILIGENT.items() for r in v[3]])
def test_diligent_refuses_what_it_refused(command, argv, option, reason, got, tmp_path, capsys):
    _check_refused([*_DILIGENT[command][0], str(tmp_path / "out"), *argv], option, reason, got, capsys)


# ---------------------------------------------------------------------- the generated options themselves
def _command(*names):
    from lumimvs.cli import cli

    cmd = cli
    for name in names:
        cmd = cmd.commands[name]
    return cmd


def _option_sets():
    """``(command path, ConfigOptions, fields that are set by other options)`` of every converted command."""
    from lumimvs.capture.commands import SIMULATE
    from lumimvs.datasets.commands import DILIGENT_PATCHMATCH, DILIGENT_RECONSTRUCT, DILIGENT_TRAIN, SYNTH
    from lumimvs.evaluate.commands import FEATURES as RECONSTRUCT_FEATURES
    from lumimvs.evaluate.commands import PATCHMATCH
    from lumimvs.features.commands import FEATURES

    return [(("features",), FEATURES, ()), (("reconstruct",), RECONSTRUCT_FEATURES, ()),
            (("reconstruct",), PATCHMATCH, ("incident_angle_sigma",)),
            (("simulate",), SIMULATE, ("patterns", "renderer", "spp", "max_depth")),
            (("diligent", "synth"), SYNTH, ("width", "height")),
            (("diligent", "train"), DILIGENT_TRAIN, ("root", "object", "network")),
            (("diligent", "reconstruct"), DILIGENT_RECONSTRUCT, ("patchmatch", "fusion")),
            (("diligent", "reconstruct"), DILIGENT_PATCHMATCH, None)]


#: Documented fields whose option keeps a written help (the docstring names code, or misses what the option means).
WRITTEN_HELP = {("FeatureConfig", "measurement_blur"), ("PatchMatchConfig", "mean_sigma"), ("SimulateConfig", "scene"),
                ("SynthConfig", "scene"), ("DiligentReconstructConfig", "method")}


@pytest.mark.parametrize("path, opts, elsewhere", _option_sets(), ids=lambda v: " ".join(v) if isinstance(v, tuple) else None)
def test_every_field_is_an_option_with_its_docstring_as_help(path, opts, elsewhere):
    from lumimvs.cli_config import field_docs, help_text

    assert opts.skipped == [] and opts.as_string == []
    params = {p.name: p for p in _command(*path).params}
    docs, cls = field_docs(opts.cls), opts.cls.__name__
    for f in dataclasses.fields(opts.cls):
        if f.name not in opts.options:
            assert elsewhere is None or f.name in elsewhere, f"{cls}.{f.name} has no option"
            continue
        param = params[opts.options[f.name].dest]
        assert param.help, f"{cls}.{f.name}: no help"
        if f.name in docs and (cls, f.name) not in WRITTEN_HELP:
            assert param.help == help_text(docs[f.name]), f"{cls}.{f.name}"


@pytest.mark.parametrize("path", [("features",), ("reconstruct",), ("simulate",), ("diligent", "synth"),
                                  ("diligent", "train"), ("diligent", "reconstruct")], ids=" ".join)
def test_no_option_name_or_argument_is_used_twice(path):
    params = _command(*path).params
    names = [o for p in params for o in [*p.opts, *p.secondary_opts]]
    assert len(names) == len(set(names))
    assert len({p.name for p in params}) == len(params)


def test_the_old_names_are_kept():
    names = {o for p in _command("reconstruct").params for o in [*p.opts, *p.secondary_opts]}
    assert names >= {"--iterations", "--source-views", "--top-k-views", "--pca", "--no-geom", "--geom-iterations",
                     "--window-radius", "--window-step", "--view-selection", "--cost-truncation", "--mean-sigma",
                     "--method", "--model", "--device", "--measurement-blur", "--adapt", "--overwrite", "--out",
                     "--executor", "--address", "--task-threads"}
    assert "--geom" not in names  # --no-geom is a lone negative alias
    names = {o for p in _command("diligent", "reconstruct").params for o in [*p.opts, *p.secondary_opts]}
    assert names >= {"--top-k", "--iterations", "--source-views", "--pca", "--no-brightness-match", "--min-pixels"}


@pytest.mark.parametrize("argv, diff", [
    (["--patchmatch-seed", "3", "--feature-seed", "4"], {"patchmatch.seed": 3, "features.seed": 4}),
    (["--geom-consistency", "--no-filter", "--propagation-distances", "1", "--propagation-distances", "3"],
     {"patchmatch.filter": False, "patchmatch.propagation_distances": [1, 3]}),
    (["--depth-min", "100", "--depth-max", "900", "--working-volume-min", "-1", "-2", "-3"],
     {"patchmatch.depth_min": 100.0, "patchmatch.depth_max": 900.0, "patchmatch.working_volume_min": [-1.0, -2.0, -3.0]}),
    (["--batch", "64", "--measurement-noise", "0.01", "--mask-saturated", "--backend", "torch"],
     {"features.batch": 64, "features.measurement_noise": 0.01, "features.mask_saturated": True,
      "patchmatch.backend": "torch"}),
], ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_reconstruct_new_options(argv, diff, got, tmp_path):
    assert main(["reconstruct", "cap", "--out", str(tmp_path / "rec"), *argv]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.pipeline:ReconstructConfig"), diff)


@pytest.mark.parametrize("argv, message", [
    (["reconstruct", "cap", "--propagation-distances", "2"], "propagation_distances must be odd"),
    (["reconstruct", "cap", "--depth-min", "100"], "give both depth_min and depth_max"),
    (["reconstruct", "cap", "--backend", "nope"], "backend must be 'auto' or one of"),
    (["simulate", "--exact-shadows", "--shadow-cell-mm", "10"], "give either --exact-shadows or --shadow-cell-mm"),
])
def test_a_configs_own_checks_are_usage_errors(argv, message, got, tmp_path, capsys):
    _check_refused([*argv, "--out", str(tmp_path / "out")], "", message, got, capsys)


def test_new_options_of_simulate_and_diligent(got, tmp_path):
    assert main(["simulate", "--out", str(tmp_path / "a"), "--full-well", "500", "--shadow-cell-mm", "40", "--chunk", "64",
                 "--exposure-headroom", "2", "--noise"]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.capture.simulate:SimulateConfig"), {
        "patterns": ["fullon", "faces"], "full_well": 500.0, "shadow_cell_mm": 40.0, "chunk": 64, "exposure_headroom": 2.0})
    assert main([*_DILIGENT["train"][0], str(tmp_path / "b"), "--steps", "10", "--steps-joint", "7", "--lr", "0.001",
                 "--reg-kind", "l1"]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.datasets.diligent_train:DiligentTrainConfig"), {
        "root": "r", "steps_sensitive": 2, "steps_insensitive": 2, "steps_joint": 7, "lr": 0.001, "reg_kind": "l1"})
    assert main([*_DILIGENT["synth"][0], str(tmp_path / "c"), "--fill", "0.5", "--headroom", "1.2"]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.datasets.diligent_synth:SynthConfig"), {"fill": 0.5, "headroom": 1.2})
    assert main([*_DILIGENT["reconstruct"][0], str(tmp_path / "d"), "--batch", "8", "--match-brightness"]) == 0
    assert got["cfg"] == _apply(_defaults("lumimvs.datasets.reconstruct:DiligentReconstructConfig"), {"batch": 8})


def test_an_unbounded_float_states_no_range():
    out = CliRunner().invoke(_command("reconstruct"), ["--help"]).output
    assert "None]" not in out and "--sigma-spatial" in out
