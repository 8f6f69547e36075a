"""The training loop: IL then RL in one workdir, checkpoints, resume, restore as a policy."""

import csv
import glob
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tiny_configs import tiny_config
from umpjax.configs import il_rl
from umpjax.learning import stages, trained
from umpjax.learning.hparams import TrainingParams
from umpjax.policies.rollout import rollout_batch, summarize
from umpjax.storage import checkpoints
from umpjax.training import stage_key, train_and_evaluate, world_from_config


def _csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


class _Lowerings(logging.Handler):
    """The names of the programs jax lowers (`jax_log_compiles`: logged whether or not
    the persistent cache then holds the compiled program)."""

    logger = logging.getLogger("jax._src.interpreters.pxla")

    def __init__(self):
        super().__init__()
        self.names = []

    def emit(self, record):
        if record.getMessage().startswith("Compiling "):
            self.names.append(record.getMessage().split()[1])


@pytest.fixture(scope="module")
def il_rl_lowerings():
    return _Lowerings()


@pytest.fixture(scope="module")
def il_rl_run(tmp_path_factory, il_rl_lowerings):
    workdir = str(tmp_path_factory.mktemp("il_rl"))
    config = tiny_config()
    _Lowerings.logger.addHandler(il_rl_lowerings)
    try:
        with jax.log_compiles():
            train_and_evaluate(config, workdir)
    finally:
        _Lowerings.logger.removeHandler(il_rl_lowerings)
    return config, workdir


@pytest.mark.slow
def test_each_stage_compiles_its_chunk_once(il_rl_run, il_rl_lowerings):
    """RL starts from IL's restored actor, placed on the device mesh: its first chunk is
    given the same placement as the chunks after it, and is not compiled again."""
    config, _ = il_rl_run
    assert config.il.epochs == config.td3.epochs == 2 and config.epochs_per_chunk == 1
    assert il_rl_lowerings.names.count("jit(train_chunk)") == 2, il_rl_lowerings.names


@pytest.mark.slow
def test_il_then_rl_in_one_workdir(il_rl_run):
    config, workdir = il_rl_run
    for stage, epochs in (("il", config.il.epochs), ("td3", config.td3.epochs)):
        rows = _csv(os.path.join(workdir, "logs", f"{stage}.csv"))
        assert [int(r["epoch"]) for r in rows] == list(range(1, epochs + 1))
        assert os.path.exists(os.path.join(workdir, f"training_{stage}.png"))
        assert os.listdir(os.path.join(workdir, "logs", stage)), "no TensorBoard events"
    assert checkpoints.latest_stage(workdir) == "td3"
    rl_rows = _csv(os.path.join(workdir, "logs", "td3.csv"))
    assert {"critic_loss", "actor_loss", "q", "reward", "discounted_coverage", "collisions"} <= set(
        rl_rows[0]
    )


@pytest.mark.slow
def test_tensorboard_reads_back_scalars_config_hparams_and_images(il_rl_run):
    """The events, read with TensorBoard's own reader, hold what training wrote."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams.plugin_data_pb2 import HParamsPluginData

    config, workdir = il_rl_run

    def events(*parts):
        reader = EventAccumulator(
            os.path.join(workdir, "logs", *parts), size_guidance={"images": 0, "tensors": 0}
        )
        return reader.Reload()

    for stage in ("il", "td3"):
        rows = _csv(os.path.join(workdir, "logs", f"{stage}.csv"))
        run = events(stage)
        coverage = run.Scalars(f"{stage}/discounted_coverage")
        assert [e.step for e in coverage] == [int(r["epoch"]) for r in rows]
        np.testing.assert_allclose(
            [e.value for e in coverage], [float(r["discounted_coverage"]) for r in rows], rtol=1e-6
        )
        text = run.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
        assert '"n_agents": 6' in text and f'"stages": "{config.stages}"' in text
        assert set(run.Tags()["images"]) == {"training_curves", "rollout"}
        assert run.Images("rollout")[0].encoded_image_string[:6] == b"GIF89a"
        assert run.Images("training_curves")[0].encoded_image_string[:4] == b"\x89PNG"

        session = events(stage, "hparams")
        content = session.PluginTagToContent("hparams")["_hparams_/session_start_info"]
        hp = HParamsPluginData.FromString(content).session_start_info.hparams
        assert hp[f"{stage}.epochs"].number_value == config[stage].epochs
        assert hp["world.n_agents"].number_value == 6
        assert not any(name.startswith("apg.") for name in hp)
        final = session.Scalars("hparams/discounted_coverage")[0]
        assert final.step == len(rows) and final.value == pytest.approx(
            float(rows[-1]["discounted_coverage"]), rel=1e-6
        )


@pytest.mark.slow
def test_rl_starts_from_the_final_il_actor(il_rl_run):
    config, workdir = il_rl_run
    _, _, il_record = trained.load_actor_params(workdir, "il")
    assert il_record["epoch"] == config.il.epochs
    # The actor is frozen during RL's first epoch, and both stages score on the same
    # held-out seeds: RL's first evaluation is IL's last one, number for number.
    il_last = _csv(os.path.join(workdir, "logs", "il.csv"))[-1]
    rl_first = _csv(os.path.join(workdir, "logs", "td3.csv"))[0]
    for name in ("discounted_coverage", "collisions", "near_collisions"):
        assert il_last[name] == rl_first[name], name


@pytest.mark.slow
def test_checkpoint_restores_as_a_policy_for_another_team_size(il_rl_run):
    config, workdir = il_rl_run
    world = world_from_config(config).replace(n_agents=9)
    for stage in ("il", None):  # None: the latest stage, here RL
        policy = trained.load_policy(workdir, stage)
        scores = summarize(
            rollout_batch(policy, jax.random.split(jax.random.PRNGKey(0), 2), world), world
        )
        assert scores["discounted_coverage"].shape == (2,)
        assert np.all((scores["discounted_coverage"] >= 0) & (scores["discounted_coverage"] <= 1))


@pytest.mark.slow
def test_a_killed_run_with_a_damaged_latest_step_finishes_as_an_uninterrupted_one(
    il_rl_run, tmp_path
):
    config, workdir = il_rl_run
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    run = subprocess.Popen(
        [
            sys.executable,
            os.path.join(root, "train.py"),
            f"--config={os.path.join(root, 'tests', 'tiny_configs.py')}",
            f"--workdir={tmp_path}",
        ],
        cwd=root,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    last_il_step = os.path.join(checkpoints.stage_dir(str(tmp_path), "il"), "2")
    deadline = time.time() + 600
    while not os.path.isdir(last_il_step) and run.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    run.send_signal(signal.SIGKILL)  # kill -9 once IL's last step is committed
    _, stderr = run.communicate()
    assert os.path.isdir(last_il_step), f"train.py stopped before IL's epoch 2: {stderr}"
    assert os.path.exists(tmp_path / ".lock"), "kill -9 leaves the lock of a dead process"
    # and then the latest step is damaged: the data chunks of IL's epoch 2 deleted (the
    # largest alone was not always read by a restore)
    for chunk in glob.glob(os.path.join(last_il_step, "state", "ocdbt.process_0", "d", "*")):
        os.remove(chunk)

    train_and_evaluate(config, str(tmp_path))  # the same command again
    for stage in ("il", "td3"):
        assert _csv(os.path.join(tmp_path, "logs", f"{stage}.csv")) == _csv(
            os.path.join(workdir, "logs", f"{stage}.csv")
        ), stage
        _, resumed, _ = trained.load_actor_params(str(tmp_path), stage)
        _, straight, _ = trained.load_actor_params(workdir, stage)
        jax.tree.map(np.testing.assert_array_equal, resumed, straight)  # same program
    assert not os.path.exists(tmp_path / ".lock")


def _listing(workdir):
    """Every file under `workdir` with its bytes."""
    out = {}
    for root, _, files in os.walk(workdir):
        for name in files:
            with open(os.path.join(root, name), "rb") as f:
                out[os.path.relpath(os.path.join(root, name), workdir)] = f.read()
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    "block, field, value",
    [
        ("network", "features", 16),
        ("il", "epochs", 3),
        ("", "seed", 1),
        ("", "epochs_per_chunk", 2),
    ],
)
def test_a_rerun_with_another_config_is_refused_before_anything_is_written(
    il_rl_run, block, field, value
):
    config, workdir = il_rl_run
    config = config.copy_and_resolve_references()
    (config[block] if block else config)[field] = value
    before = _listing(workdir)
    name = f"{block}.{field}" if block else field
    with pytest.raises(ValueError, match=rf"another config: {name}={value} \(was "):
        train_and_evaluate(config, workdir)
    assert _listing(workdir) == before


@pytest.mark.slow
def test_logging_fields_may_change_when_asked(il_rl_run, tmp_path, capsys):
    config, workdir = il_rl_run
    shutil.copytree(workdir, tmp_path / "run")
    config = config.copy_and_resolve_references()
    config.epochs_per_chunk = 2
    train_and_evaluate(config, str(tmp_path / "run"), allow_config_change=True)
    assert "[td3] already complete (2/2 epochs)" in capsys.readouterr().out
    assert checkpoints.read_config(str(tmp_path / "run")).epochs_per_chunk == 2


@pytest.mark.slow
def test_a_stage_refuses_an_upstream_that_changed_under_it(il_rl_run, tmp_path):
    config, workdir = il_rl_run
    shutil.copytree(workdir, tmp_path / "run")
    run = str(tmp_path / "run")
    # IL trained on after RL finished: IL's checkpoint is now epoch 3.
    mngr = checkpoints.manager(run, "il")
    world = world_from_config(config)
    learner = stages.make_stage(TrainingParams.from_config(config), "il")
    state, record = checkpoints.restore(mngr, stages.abstract_state(learner, world))
    checkpoints.save(mngr, 3, state, {**record, "epoch": 3})
    with pytest.raises(
        ValueError,
        match="td3: trained from il epoch 2, but il's checkpoint "
        ".* is now epoch 3: the stages are out of step",
    ):
        train_and_evaluate(config, run)


def test_a_workdir_in_use_is_refused_and_left_alone(tmp_path):
    (tmp_path / ".lock").write_text(f"{os.getpid()}\n")  # alive: this very process
    with pytest.raises(ValueError, match=f"in use by process {os.getpid()}"):
        train_and_evaluate(tiny_config(), str(tmp_path))
    assert sorted(os.listdir(tmp_path)) == [".lock"]


@pytest.mark.parametrize("make_bad", ["file", "unwritable"])
def test_a_workdir_that_cannot_be_written_is_one_line(tmp_path, make_bad):
    if make_bad == "file":
        workdir = tmp_path / "a_file"
        workdir.write_text("")
        expected = "is a file, not a directory"
    else:
        if os.geteuid() == 0:
            pytest.skip("root writes anywhere")
        tmp_path.chmod(0o500)
        workdir, expected = tmp_path / "run", "is not writable"
    try:
        with pytest.raises(ValueError, match=expected):
            train_and_evaluate(tiny_config(), str(workdir))
    finally:
        tmp_path.chmod(0o700)


class _FakeState(NamedTuple):
    actor_params: dict
    epoch: jax.Array

    @property
    def policy_params(self):
        return self.actor_params


def _fake_stage(nan_at_epoch: int, where: str):
    """A stand-in learner (no GNN to compile) whose epoch `nan_at_epoch` turns `where`
    ('loss' or 'params') into NaN."""

    def train_chunk(state, epochs):
        metrics = {"loss": []}
        for _ in range(epochs):
            epoch = int(state.epoch) + 1
            poison = epoch == nan_at_epoch
            params = {
                "w": state.actor_params["w"] * (np.nan if poison and where == "params" else 1.0)
            }
            state = _FakeState(params, jnp.array(epoch, jnp.int32))
            metrics["loss"].append(np.nan if poison and where == "loss" else 1.0 / epoch)
        return state, {"loss": np.array(metrics["loss"])}

    def init(key, actor_params=None):
        return _FakeState({"w": jnp.ones(3)}, jnp.array(0, jnp.int32))

    return lambda params, name: stages.Learner(None, init, train_chunk, 4)


@pytest.mark.parametrize(
    "where, quantity", [("loss", "loss=nan"), ("params", "actor_params/w holds NaN or Inf")]
)
def test_a_non_finite_chunk_stops_training_and_keeps_the_last_finite_checkpoint(
    tmp_path, monkeypatch, where, quantity
):
    from umpjax import training, training_log

    monkeypatch.setattr(stages, "make_stage", _fake_stage(3, where))
    config = tiny_config()
    params = TrainingParams.from_config(config)
    log = training_log.TrainingLog(config, params.run.eval_seed)
    with pytest.raises(ValueError) as error:
        training.run_stage(params, "il", str(tmp_path), log)
    assert str(error.value).startswith(f"il epoch 3: {quantity}: training diverged")
    assert "the last finite checkpoint (il epoch 2) stays the latest" in str(error.value)
    assert checkpoints.manager(str(tmp_path), "il").latest_step() == 2
    assert [int(r["epoch"]) for r in _csv(os.path.join(tmp_path, "logs", "il.csv"))] == [1, 2]


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        trained.load_policy(str(tmp_path))


def test_checkpoint_of_another_network_is_a_clear_error(tmp_path):
    from umpjax.learning.imitation.learner import make_imitation

    config = tiny_config()
    learner = make_imitation(TrainingParams.from_config(config))
    checkpoints.save(
        checkpoints.manager(str(tmp_path), "il"),
        1,
        learner.init(jax.random.PRNGKey(0)),
        {"epoch": 1, "history": []},
    )
    config.network.num_layers = 2  # config.json now describes a network with another layer
    checkpoints.write_config(str(tmp_path), config)
    with pytest.raises(ValueError, match=r"il/1: its state does not fit .*layer_1"):
        trained.load_actor_params(str(tmp_path), "il")


def test_unknown_stage_is_a_clear_error(tmp_path):
    config = tiny_config()
    config.stages = "il,ppo"
    with pytest.raises(ValueError, match="ppo"):
        train_and_evaluate(config, str(tmp_path))


@pytest.mark.slow
def test_report_regenerates_tables_and_figures_from_the_workdir(il_rl_run):
    from umpjax import paper_report

    config, workdir = il_rl_run
    small = dict(horizon=config.world.horizon, gif=False)
    path = paper_report.write_report(
        workdir,
        num_sims=2,
        log=lambda *a: None,
        table1_overrides=dict(small, n_agents="6", density="1"),
        grid_overrides=dict(small, n_agents="6,8", density="0.5,1"),
        scenarios_overrides=dict(scenario="uniform,two_lines"),
        delay_overrides=dict(comm_interval="0,0.2"),
    )
    paper = os.path.dirname(path)
    with open(path) as f:
        text = f.read()
    for section in (
        "Table I",
        "Table II",
        "Discounted coverage",
        "Start layouts",
        "Communication delay",
        "Training",
    ):
        assert section in text, section
    for policy in ("lsap", "capt", "gnn_il", "gnn_td3", "hop0", "hop1"):
        assert f"| {policy} |" in text, policy
    for figure in (
        "table1/coverage.png",
        "grid/coverage_heatmap.png",
        "grid/coverage_by_n.png",
        "grid/coverage_by_density.png",
        "delay/delay.png",
        "training_il.png",
        "training_td3.png",
    ):
        assert os.path.exists(os.path.join(paper, figure)), figure
        assert figure in text, figure
    rows = _csv(os.path.join(paper, "grid", "table2.csv"))
    assert len(rows) == 4  # one row per density, for the learned policy and CAPT beside it
    assert os.path.exists(os.path.join(paper, "grid", "delta_vs_capt.png"))
    assert "grid/delta_vs_capt.png" in text


@pytest.mark.slow
def test_report_refuses_a_bad_grid_policy_before_any_work(il_rl_run, tmp_path):
    from umpjax import paper_report

    _, workdir = il_rl_run
    shutil.copytree(workdir, tmp_path / "run", ignore=shutil.ignore_patterns("paper"))
    with pytest.raises(ValueError, match="unknown policy 'foo'"):
        paper_report.write_report(str(tmp_path / "run"), grid_policy="foo", log=lambda *a: None)
    assert not os.path.exists(tmp_path / "run" / "paper")


def test_every_stage_keeps_the_contract():
    """Every learner state restores into its stage's own `init` (no other stage built) and
    exports the actor's parameters; a fine-tuning stage needs the parameters it starts
    from."""
    config = tiny_config()
    world = world_from_config(config)
    for name in stages.REGISTRY:
        stage = stages.make_stage(TrainingParams.from_config(config), name)
        assert stage.epochs == config[name].epochs
        like = stages.abstract_state(stage, world)
        assert like.epoch.shape == ()
        assert jax.tree.structure(like.policy_params) == jax.tree.structure(
            stages.abstract_actor_params(stage.actor, world)
        )
        if stages.REGISTRY[name].starts_from is not None:
            with pytest.raises(ValueError, match=f"{name} fine-tunes a trained actor"):
                stage.init(jax.random.PRNGKey(0))


def test_every_stage_starts_from_its_own_key():
    keys = [np.asarray(stage_key(0, stage)) for stage in stages.REGISTRY]
    assert len({k.tobytes() for k in keys}) == len(stages.REGISTRY)
    # and the seed still decides them
    assert not np.array_equal(np.asarray(stage_key(1, "il")), np.asarray(stage_key(0, "il")))


@pytest.mark.slow
def test_exported_workdir_loads_evaluates_and_reports_like_the_training_one(il_rl_run, tmp_path):
    from umpjax import paper_report

    config, workdir = il_rl_run
    out = str(tmp_path / "shipped")
    assert trained.export_policies(workdir, out) == ["il", "td3"]
    assert not os.path.exists(os.path.join(out, "checkpoints"))  # no buffers, no optimizers
    for stage in ("il", "td3"):
        _, exported, record = trained.load_actor_params(out, stage)
        _, params, params_record = trained.load_actor_params(workdir, stage)
        jax.tree.map(np.testing.assert_array_equal, exported, params)
        assert record == params_record
    assert checkpoints.latest_stage(out) == "td3"
    before = sorted(os.walk(out))
    small = dict(horizon=config.world.horizon, gif=False)
    paper = str(tmp_path / "paper")
    paper_report.write_report(
        out,
        num_sims=2,
        log=lambda *a: None,
        table1_overrides=dict(small, n_agents="6", density="1"),
        grid_overrides=dict(small, n_agents="6,8", density="0.5,1"),
        scenarios_overrides=dict(scenario="uniform"),
        delay_overrides=dict(comm_interval="0"),
        out=paper,
    )
    assert os.path.exists(os.path.join(paper, "report.md"))
    assert sorted(os.walk(out)) == before  # the shipped folder is not modified
    with pytest.raises(FileExistsError, match="exists"):
        trained.export_policies(workdir, out)


def test_sigint_inside_a_long_compiled_chunk_stops_within_seconds_and_resumes(tmp_path, capsys):
    """The IL chunk of epoch 2 runs a minute in one compiled call (tests/slow_chunk.py):
    SIGINT there ends train.py within seconds, with one line naming the epoch the same
    command resumes from, exit status 130, the lock released and epoch 1's checkpoint
    whole; the same config and workdir then resume there. The run's plain output (not a
    terminal) says what it compiles, how long that took, and the ETA after epoch 1."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    run = subprocess.Popen(
        [
            sys.executable,
            os.path.join(root, "tests", "slow_chunk.py"),
            f"--config={os.path.join(root, 'tests', 'tiny_configs.py')}",
            "--config.stages=il",
            f"--workdir={tmp_path}",
        ],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines = []
    for line in run.stdout:  # until epoch 1 is checkpointed and epoch 2 is under way
        lines.append(line)
        if line.startswith("[il] epoch 1/2"):
            break
    time.sleep(1.0)
    start = time.monotonic()
    run.send_signal(signal.SIGINT)
    stdout, stderr = run.communicate(timeout=60)
    seconds = time.monotonic() - start
    assert run.returncode == 130, stderr
    assert seconds < 10, f"{seconds:.1f} s from SIGINT to exit"
    assert stderr.splitlines()[-1] == "interrupted at il epoch 1; the same command resumes"
    assert [line.split(" in ")[0] for line in lines[1:3]] == [
        "[il] compiling a chunk of 1 epoch(s) …\n",
        "[il] compiled",
    ]
    # one stage: the run's ETA is the stage's
    assert re.fullmatch(r"\[il\] [\d.]+ s an epoch: ETA il (\d+m\d\ds), the run \1\n", lines[3])
    assert not os.path.exists(tmp_path / ".lock")
    assert checkpoints.manager(str(tmp_path), "il").all_steps() == [1]

    config = tiny_config()
    config.stages = "il"
    train_and_evaluate(config, str(tmp_path))  # the same command again
    assert f"[il] resumed from epoch 1 in {tmp_path}" in capsys.readouterr().out
    assert checkpoints.manager(str(tmp_path), "il").latest_step() == 2


def test_a_run_past_two_hours_on_a_cpu_names_the_variant_that_fits_once():
    from umpjax import training_log

    estimate = training_log.Estimate({"il": 400, "td3": 300})
    first = estimate.lines("il", 30.0, 1, "cpu")
    assert first == [
        "[il] 30 s an epoch: ETA il 3h19m, the run at least 3h19m (td3's 300 epochs not timed yet)",
        f"[il] more than 2 hours on this CPU: {training_log.CPU_VARIANT}",
    ]
    # It names variants that exist, with their times: the paper's IL then TD3, and APG's.
    variant = training_log.CPU_VARIANT
    assert variant.startswith("configs/il_rl.py:td3 ") and "TD3 41 min" in variant
    assert il_rl.get_config("td3").stages == "il,td3"
    assert ":wide reaches" in variant and "IL 38 min + APG 39 min" in variant
    assert il_rl.get_config("wide").stages == "il,apg"
    assert ":fast above them in 13 min on two cores" in variant
    assert il_rl.get_config("fast").apg.epochs == 40
    assert estimate.lines("td3", 30.0, 0, "cpu") == [
        "[td3] 30 s an epoch: ETA td3 2h30m, the run 2h30m"
    ]
    assert len(training_log.Estimate({"il": 400}).lines("il", 30.0, 1, "gpu")) == 1
    assert len(training_log.Estimate({"il": 400}).lines("il", 1.0, 1, "cpu")) == 1


def test_an_old_workdir_that_calls_the_stage_rl_is_read_as_td3(il_rl_run, tmp_path):
    """A workdir of an earlier version (an `rl` block, stages 'il,rl', checkpoints/rl,
    policies/rl) loads, lists and exports its TD3 policy through the one alias,
    `policy_names.RENAMED`; a results row `gnn_rl` reads as `gnn_td3`."""
    import json

    from umpjax.evaluation.params import parse_policies

    config, new = il_rl_run
    assert config.stages == "il,td3"
    old = str(tmp_path / "old")
    shutil.copytree(new, old, ignore=shutil.ignore_patterns("paper"))
    with open(os.path.join(old, "config.json")) as f:
        written = json.load(f)
    written["rl"], written["stages"] = written.pop("td3"), "il,rl"
    with open(os.path.join(old, "config.json"), "w") as f:
        json.dump(written, f)
    for path in ("checkpoints/{}", "logs/{}.csv", "training_{}.png"):
        os.rename(os.path.join(old, path.format("td3")), os.path.join(old, path.format("rl")))

    assert checkpoints.trained_stages(old) == ["il", "td3"]
    assert checkpoints.read_config(old).stages == "il,td3"
    _, old_params, old_record = trained.load_actor_params(old, "td3")
    _, new_params, _ = trained.load_actor_params(new, "td3")
    jax.tree.map(np.testing.assert_array_equal, old_params, new_params)
    assert old_record["epoch"] == config.td3.epochs

    exported = str(tmp_path / "exported")
    assert trained.export_policies(old, exported) == ["il", "td3"]
    for path in ("logs/td3.csv", "training_td3.png"):
        assert os.path.isfile(os.path.join(exported, path)), path
    os.rename(os.path.join(exported, "policies", "td3"), os.path.join(exported, "policies", "rl"))
    _, from_export, _ = trained.load_actor_params(exported)
    jax.tree.map(np.testing.assert_array_equal, from_export, new_params)
    assert parse_policies("gnn_rl,lsap") == ("gnn_td3", "lsap")
