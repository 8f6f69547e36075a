"""Evaluation under faults (issue 24): a full disk, damaged or leftover files, a memory gate
that counts the simulations and seeds, checkpoint identity by resolved path, the stage and
epoch of every learned row, a checkpoint that is still training."""

import dataclasses
import errno
import glob
import json
import os
import shutil

import numpy as np
import pytest
from test_evaluation import tiny_params

from tiny_configs import tiny_config as training_config
from umpjax.evaluation import evaluation, memory, plans, results_files
from umpjax.evaluation.results import previous_results

SHIPPED = os.path.join(os.path.dirname(__file__), os.pardir, "pretrained", "cpu")


def _quiet(*args):
    pass


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """hop0 evaluated once (N = 6, ρ = 1, 2 simulations: shapes test_evaluation.py compiled)."""
    path = str(tmp_path_factory.mktemp("faults"))
    evaluation.evaluate(tiny_params(), path, log=_quiet)
    return path


def _copy(workdir, tmp_path):
    shutil.copytree(workdir, tmp_path, dirs_exist_ok=True)
    return str(tmp_path)


def _files(path):
    out = {}
    for name in sorted(os.listdir(path)):
        if os.path.isfile(os.path.join(path, name)):
            with open(os.path.join(path, name), "rb") as f:
                out[name] = f.read()
    return out


def test_a_full_disk_changes_nothing_and_the_next_run_works(workdir, tmp_path, monkeypatch):
    path = _copy(workdir, tmp_path)
    before = _files(path)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(results_files.np, "savez", full)  # coverage.npz, after results.json
    with pytest.raises(OSError) as error:
        evaluation.evaluate(tiny_params(policies="lsap"), path, log=_quiet)
    assert str(error.value) == (
        f"[Errno 28] workdir={path!r}: writing the results of lsap N=6 ρ=1 failed (No space "
        f"left on device); nothing of it was written: the workdir holds what it held before"
    )
    assert _files(path) == before  # results.json, coverage.npz, table.md, figures
    assert sorted(os.listdir(path)) == sorted(before)  # no temporaries, no lock
    monkeypatch.undo()
    rows = evaluation.evaluate(tiny_params(policies="lsap"), path, log=_quiet)["rows"]
    assert [r["policy"] for r in rows] == ["hop0", "lsap"]
    assert len(results_files.load_curves(path)) == 2


DAMAGES = {
    "results.json": ("results.json", b'{"rows": [', "damaged, not JSON"),
    "coverage.npz": ("coverage.npz", b"PK\x03\x04 truncated", "coverage.npz: damaged (BadZipFile"),
    "a row missing a field": ("results.json", None, "damaged, row 0 has no field 'density'"),
}


@pytest.mark.parametrize("damage", DAMAGES)
def test_a_damaged_file_is_named_and_set_aside_never_overwritten(workdir, tmp_path, damage, capsys):
    path = _copy(workdir, tmp_path)
    name, text, message = DAMAGES[damage]
    if text is None:  # a hand-edited row
        results = json.load(open(os.path.join(path, name)))
        del results["rows"][0]["density"]
        text = json.dumps(results).encode()
    with open(os.path.join(path, name), "wb") as f:
        f.write(text)
    partner = "coverage.npz" if name == "results.json" else "results.json"
    with open(os.path.join(path, partner), "rb") as f:
        partner_bytes = f.read()
    for leftover in ("results.json.tmp1234", "coverage.npz.tmp", ".staging-x/coverage.npz"):
        os.makedirs(os.path.dirname(os.path.join(path, leftover)), exist_ok=True)
        open(os.path.join(path, leftover), "w").close()
    lines = []
    rows = evaluation.evaluate(tiny_params(policies="lsap"), path, log=lines.append)["rows"]
    assert not [line for line in lines if line.startswith("warning")]  # not on stdout
    warnings = capsys.readouterr().err.splitlines()
    assert len(warnings) == 1 and message in warnings[0] and warnings[0].startswith("warning")
    assert "moved to" in warnings[0] and "starts the workdir afresh" in warnings[0]
    (aside,) = glob.glob(os.path.join(path, f"{name}.damaged-*"))
    assert open(aside, "rb").read() == text  # kept as it was
    (partner_aside,) = glob.glob(os.path.join(path, f"{partner}.damaged-*"))
    assert open(partner_aside, "rb").read() == partner_bytes
    assert [r["policy"] for r in rows] == ["lsap"]
    assert sum("removed" in line for line in lines) == 3
    assert not glob.glob(os.path.join(path, "*.tmp*")) + glob.glob(os.path.join(path, ".staging*"))


def test_redrawing_a_damaged_workdir_names_the_file(workdir, tmp_path):
    path = _copy(workdir, tmp_path)
    curves = np.load(os.path.join(path, "coverage.npz"))
    np.savez(os.path.join(path, "coverage.npz"), **{k: curves[k][:0] for k in curves.files})
    with pytest.raises(ValueError, match=r"coverage.npz: damaged, no curve of row 0 of results"):
        results_files.redraw_figures(path)


def _fake_checkpoint(path, num_seeds=1):
    """A training workdir's config.json and an (empty) exported IL policy: enough for
    make_plan, which loads nothing."""
    config = training_config()
    config.num_seeds = num_seeds
    os.makedirs(path, exist_ok=True)
    with open(os.path.join(path, "config.json"), "w") as f:
        f.write(config.to_json())
    first = path if num_seeds == 1 else os.path.join(path, "seed_0")
    os.makedirs(os.path.join(first, "policies", "il"), exist_ok=True)
    return path


def test_the_memory_gate_counts_the_seeds_of_a_checkpoint(tmp_path, monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: (100_000_000, "test RAM"))
    params = tiny_params(policies="gnn_il", checkpoint=_fake_checkpoint(str(tmp_path / "one")))
    plans.make_plan(params)  # 2 simulations of one seed fit
    many = _fake_checkpoint(str(tmp_path / "many"), num_seeds=1000)
    with pytest.raises(ValueError) as error:
        plans.make_plan(dataclasses.replace(params, checkpoint=many))
    assert "num_sims=2 of each of 1000 seeds (num_seeds of the checkpoint)" in str(error.value)
    assert "more than the 0.1 GB of test RAM; lower num_sims" in str(error.value)


def test_a_checkpoint_is_one_identity_however_it_is_written(tmp_path, monkeypatch):
    _fake_checkpoint(str(tmp_path / "runs" / "rel"))
    monkeypatch.chdir(tmp_path)
    resolved = str(tmp_path / "runs" / "rel")
    for written in ("runs/rel", "runs/rel/", "./runs//rel", resolved, resolved + "/"):
        plan = plans.make_plan(tiny_params(policies="gnn_il", checkpoint=written))
        assert plan.checkpoint == resolved, written
    # an evaluation workdir that holds rows of another training, or of a path recorded
    # relative to an unknown directory, is refused; the same one written otherwise is not
    evaluated = tmp_path / "eval"
    evaluated.mkdir()
    for recorded, refused in ((resolved + "/", None), ("runs/rel", "relative"), ("/x", "/x")):
        results = {"rows": [], "config": {"seed": 0, "world": {}, "checkpoint": recorded}}
        (evaluated / "results.json").write_text(json.dumps(results))
        np.savez(
            evaluated / "coverage.npz", policy=[], n_agents=[], density=[], mean=[], std=[], ci95=[]
        )
        if refused is None:
            assert previous_results(str(evaluated), plan, _quiet)[0] == []
        else:
            with pytest.raises(ValueError, match=f"another config: checkpoint=.*{refused}"):
                previous_results(str(evaluated), plan, _quiet)


def test_learned_rows_record_their_stage_and_epoch_and_training_is_said(tmp_path):
    checkpoint = str(tmp_path / "cpu")
    shutil.copytree(SHIPPED, checkpoint)
    (tmp_path / "cpu" / ".lock").write_text(f"{os.getpid()}\n")  # as if training now
    out, lines = str(tmp_path / "eval"), []
    params = tiny_params(policies="gnn", checkpoint=checkpoint)
    evaluation.evaluate(params, out, log=lines.append)
    assert f"gnn: apg epoch 200 of {checkpoint} (still training, process {os.getpid()}: " in (
        "\n".join(lines)
    )
    results = evaluation.evaluate(dataclasses.replace(params, policies="gnn_il"), out, log=_quiet)
    assert results["config"]["stages"] == {"gnn": "apg", "gnn_il": "il"}
    stages = [(r["policy"], r["stage"], r["epoch"]) for r in results["rows"]]
    assert stages == [("gnn", "apg", 200), ("gnn_il", "il", 70)]
