"""Checkpoints with orbax: atomic saves of a training stage, resume, exported policies.

This module reads and writes files only; what a stage's state looks like, and so how a
workdir's policy is loaded, is `umpjax.learning.trained`'s business (through
`umpjax.learning.stages`).

Layout of a workdir: `config.json` (the training config, written once), and one orbax
`CheckpointManager` directory per stage, `checkpoints/<stage>/<epoch>`, each step holding
the stage's whole learner state (so a killed run resumes exactly) and a JSON record of the
epoch. An exported workdir (`umpjax.learning.trained.export_policies`, what `pretrained/` ships)
holds instead, per stage, only the policy the stage exports, `policies/<stage>` (a few
hundred kB, no replay buffer or optimizer state), and its record; it evaluates and
analyses like a training workdir but cannot resume training.
"""

from __future__ import annotations

import contextlib
import errno
import glob
import json
import logging
import os
import re
import shutil
import sys
import threading
import time
from typing import Any

import jax
import ml_collections
import orbax.checkpoint as ocp

from umpjax.policies import policy_names
from umpjax.runtime import devices
from umpjax.storage import workdirs

# The JSON files of an orbax directory (besides *.json): a garbled one is named
JSON_FILES = ("_METADATA", "_CHECKPOINT_METADATA", "_sharding", "metadata", "process_0")


def warn(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def stage_path(workdir: str, pattern: str, stage: str) -> str:
    """The path `pattern` ('checkpoints/{}', 'logs/{}.csv') of `stage` in `workdir`, or
    of the stage's name in an earlier version (`policy_names.RENAMED`: 'checkpoints/rl')
    when only that one exists."""
    new = os.path.join(os.path.abspath(workdir), pattern.format(stage))
    for old, name in policy_names.RENAMED.items():
        renamed = os.path.join(os.path.abspath(workdir), pattern.format(old))
        if name == stage and not os.path.exists(new) and os.path.exists(renamed):
            return renamed
    return new


def stage_dir(workdir: str, stage: str) -> str:
    return stage_path(workdir, os.path.join("checkpoints", "{}"), stage)


def policy_dir(workdir: str, stage: str) -> str:
    return stage_path(workdir, os.path.join("policies", "{}"), stage)


def seed_workdirs(workdir: str, config) -> list[str]:
    """Where each seed of a training config (`seed`, `num_seeds`) keeps its checkpoints,
    logs and config: `workdir` itself for one seed, else `workdir/seed_<seed>` for each of
    `num_seeds` consecutive seeds (each a one-seed workdir of its own)."""
    seeds = config.get("num_seeds", 1)
    if seeds == 1:
        return [workdir]
    return [os.path.join(workdir, f"seed_{config['seed'] + i}") for i in range(seeds)]


def has_checkpoint(workdir: str, stage: str) -> bool:
    """Whether `workdir` holds a learner checkpoint of `stage`."""
    return (
        os.path.isdir(stage_dir(workdir, stage))
        and manager(workdir, stage).latest_step() is not None
    )


def has_exported_policy(workdir: str, stage: str) -> bool:
    """Whether `workdir` holds `stage`'s exported policy (`policies/<stage>`)."""
    return os.path.isdir(policy_dir(workdir, stage))


def has_policy(workdir: str, stage: str) -> bool:
    """Whether `workdir` holds a trained policy of `stage` (checkpoint or export)."""
    return has_checkpoint(workdir, stage) or has_exported_policy(workdir, stage)


def seed_dirs(workdir: str) -> list[str]:
    """The `seed_<seed>` workdirs of a top folder trained with `num_seeds` > 1 (its
    config.json says so), else []."""
    if not os.path.exists(os.path.join(workdir, "config.json")):
        return []
    config = read_config(workdir)
    return seed_workdirs(workdir, config) if config.get("num_seeds", 1) > 1 else []


def check_one_seed(workdir: str) -> None:
    """ValueError in one line if `workdir` is the top folder of a multi-seed training,
    which holds no policy of its own: say how to name a seed."""
    seeds = seed_dirs(workdir)
    if seeds:
        raise ValueError(
            f"checkpoint={workdir!r}: holds the workdirs of {len(seeds)} seeds, not a "
            f"policy of its own; name one seed, e.g. {seeds[0]}"
        )


def trained_stages(workdir: str) -> list[str]:
    """The stages of `workdir` with a trained policy, in pipeline order (of a multi-seed
    top folder: those every seed has)."""
    dirs = seed_dirs(workdir) or [workdir]
    return [stage for stage in policy_names.stages() if all(has_policy(d, stage) for d in dirs)]


def manager(workdir: str, stage: str, max_to_keep: int = 2) -> ocp.CheckpointManager:
    """orbax saves into a temporary directory and renames it on commit: never half-written."""
    return ocp.CheckpointManager(
        stage_dir(workdir, stage),
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
    )


def _write_failure(error: Exception) -> str:
    """Why a write failed, short: orbax reports a full disk as an OSError or as a
    tensorstore ValueError ('RESOURCE_EXHAUSTED: ... No space left on device')."""
    if getattr(error, "errno", None) == errno.ENOSPC or "No space left on device" in str(error):
        return "no space left on device"
    return _first_line(error)


class _MainThreadOnly:
    """A stream that passes on what the main thread writes and drops the rest."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> int:
        if threading.current_thread() is threading.main_thread():
            return self.stream.write(text)
        return len(text)

    def __getattr__(self, name: str):
        return getattr(self.stream, name)


@contextlib.contextmanager
def _quiet():
    """orbax and tensorstore report every failed thread of a save or restore with a
    traceback: orbax logs them, tensorstore prints them from its own threads, also after
    the call returned. Silenced while the block runs, and for good once it failed (the
    failure itself is the caller's one line)."""
    absl_logger, stderr = logging.getLogger("absl"), sys.stderr
    level = absl_logger.level
    absl_logger.setLevel(logging.CRITICAL)
    sys.stderr = _MainThreadOnly(stderr)
    try:
        yield
    except Exception:
        # orbax's abandoned tasks log "Task exception was never retrieved" when collected
        logging.getLogger("asyncio").setLevel(logging.CRITICAL)
        stderr = sys.stderr
        raise
    finally:
        absl_logger.setLevel(level)
        sys.stderr = stderr


@contextlib.contextmanager
def _written(what: str, temporaries: str, remedy: str):
    """Runs an orbax save of `what`, uninterrupted (`workdirs.uninterrupted`) and quiet
    (`_quiet`). If it fails (a full disk), its temporaries (the glob `temporaries`) are
    removed and an OSError says it in one line, with `remedy`."""
    running = set(threading.enumerate())
    try:
        with workdirs.uninterrupted(), _quiet():
            yield
    except (OSError, ValueError) as error:
        deadline = time.monotonic() + 10
        for thread in set(threading.enumerate()) - running:  # its writes still under way
            _join_by(thread, deadline)
        for tmp in glob.glob(temporaries):
            shutil.rmtree(tmp, ignore_errors=True)
        raise OSError(f"{what}: cannot be written ({_write_failure(error)}); {remedy}") from None


def _join_by(thread: threading.Thread, deadline: float) -> None:
    """Waits for `thread` until `deadline` (time.monotonic); one started but not yet
    running (join raises RuntimeError then) is waited for until it runs."""
    while True:
        try:
            return thread.join(timeout=max(deadline - time.monotonic(), 0.0))
        except RuntimeError:
            if time.monotonic() >= deadline:
                return
            time.sleep(0.01)


def save(mngr: ocp.CheckpointManager, epoch: int, state: Any, record: dict) -> None:
    """Saves step `epoch` (uninterrupted). A failed save (a full disk) leaves the earlier
    steps as they were and no temporary: OSError in one line."""
    with _written(
        f"checkpoint {mngr.directory}/{epoch}",
        f"{mngr.directory}/{epoch}.orbax-checkpoint-tmp*",
        "the earlier steps are intact: free space, then run the same command to resume",
    ):
        try:
            mngr.save(
                epoch,
                args=ocp.args.Composite(
                    state=ocp.args.StandardSave(state), record=ocp.args.JsonSave(record)
                ),
            )
        except BaseException:
            with contextlib.suppress(Exception):  # the failed step's other writes end first
                mngr.wait_until_finished()
            raise
        mngr.wait_until_finished()


def _target(like: Any) -> Any:
    """The abstract tree orbax restores into: `like`'s shapes and dtypes, whole on every
    device, whatever devices the checkpoint was written from."""
    return devices.replicated(jax.tree.map(ocp.utils.to_shape_dtype_struct, like))


def _restore_step(mngr: ocp.CheckpointManager, abstract: Any, epoch: int):
    with _quiet():
        restored = mngr.restore(
            epoch,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract), record=ocp.args.JsonRestore()
            ),
        )
    return restored.state, restored.record


def _does_not_fit(error: Exception) -> bool:
    """orbax's error for a state of another shape or structure (a plain ValueError; a
    truncated JSON file raises its subclass JSONDecodeError, a missing item KeyError, a
    damaged data file a ValueError with tensorstore's status, 'OUT_OF_RANGE: ...')."""
    return type(error) is ValueError and not re.match(r"[A-Z_]{5,}: ", str(error))


def _first_line(error: Exception) -> str:
    return (
        f"{type(error).__name__}: {str(error).strip().splitlines()[0][:160]}"
        if str(error).strip()
        else type(error).__name__
    )


def _damage(directory: str, error: Exception) -> str:
    """What makes the orbax directory `directory` unreadable, in a few words: its first
    file of 0 bytes or JSON file (orbax's metadata, `record.json`) that does not parse,
    else `error`'s first line."""
    for root, folders, files in os.walk(directory):
        folders.sort()
        for name in sorted(files):
            path = os.path.join(root, name)
            if os.path.getsize(path) == 0:
                return f"{path} is empty"
            if name in JSON_FILES or name.endswith(".json"):
                try:
                    with open(path) as f:
                        json.load(f)
                except (OSError, ValueError):
                    return f"{path} is not valid JSON"
    return _first_line(error)


def _misfit(error: Exception) -> str:
    """The first line of orbax's error for a tree of another structure (it lists every key
    of both trees)."""
    lines = str(error).split(". Expected", 1)[0].splitlines()
    reason = lines[0]
    if reason.endswith(":") and len(lines) > 1:  # "trees do not match:", then a path
        reason += " " + lines[1].strip().rstrip(":")
    return reason


def restore(mngr: ocp.CheckpointManager, like: Any, epoch: int | None = None, warn=warn):
    """(state, record) at `epoch` (default: the newest intact step), shaped like the pytree
    `like`.

    A step that cannot be read (a data file deleted or truncated, `state/` removed, files
    of 0 bytes) is skipped with one line to `warn` naming it, and the next older step is
    tried. ValueError in one line when no step can be read, or when the steps hold a state
    of another shape (another version or config).
    """
    abstract = _target(like)
    steps = [epoch] if epoch is not None else sorted(mngr.all_steps(), reverse=True)
    failures = []
    for step in steps:
        try:
            state, record = _restore_step(mngr, abstract, step)
        except Exception as error:  # noqa: BLE001 — orbax raises a zoo of types on bad files
            failures.append((step, error))
            continue
        for bad, error in failures:
            warn(
                f"warning: checkpoint {mngr.directory}/{bad} is unreadable "
                f"({_damage(f'{mngr.directory}/{bad}', error)}); using step {step}"
            )
        return state, record
    fit = [(step, error) for step, error in failures if _does_not_fit(error)]
    if fit:
        step, error = fit[0]
        raise ValueError(
            f"checkpoint {mngr.directory}/{step}: its state does not fit this "
            f"version's learner ({_misfit(error)}); it was written by another version "
            f"or config: train again in a new workdir"
        )
    raise ValueError(
        f"checkpoint {mngr.directory}: no intact step ("
        + "; ".join(
            f"{step}: {_damage(f'{mngr.directory}/{step}', error)}" for step, error in failures
        )
        + "); train again in a new workdir"
    )


def discard_after(mngr: ocp.CheckpointManager, epoch: int, warn=warn) -> None:
    """Deletes the steps newer than `epoch`, the step a run resumes from (unreadable ones it
    skipped, or a seed's step that the other seeds of the run did not reach), so that
    training can write those steps again."""
    for step in mngr.all_steps():
        if step > epoch:
            warn(
                f"warning: deleting the checkpoint {mngr.directory}/{step}: training "
                f"resumes from step {epoch} and writes it again"
            )
            mngr.delete(step)


def write_config(workdir: str, config: ml_collections.ConfigDict) -> None:
    """Stores the training config beside the checkpoints (atomically), so analysis code can
    rebuild the network without being told its sizes."""
    os.makedirs(workdir, exist_ok=True)
    with workdirs.atomic_write(os.path.join(workdir, "config.json")) as f:
        f.write(config.to_json_best_effort(indent=2))


def read_config(workdir: str) -> ml_collections.ConfigDict:
    path = os.path.join(workdir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(
            f"checkpoint={workdir!r}: no config.json there; pass the --workdir of a train.py run"
        )
    try:
        with open(path) as f:
            config = ml_collections.ConfigDict(json.load(f))
    except (OSError, ValueError, TypeError) as error:
        raise ValueError(
            f"{path}: not a training config written by train.py ({_first_line(error)})"
        ) from None
    for block in ("world", "network"):  # what a reader rebuilds the policy from
        if not isinstance(config.get(block), ml_collections.ConfigDict):
            raise ValueError(
                f"{path}: not a training config written by train.py (no {block!r} block)"
            )
    return _renamed(config)


def _renamed(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """A config.json of an earlier version in this version's names (`policy_names.RENAMED`):
    its `rl` block as `td3`, its `stages` 'il,rl' as 'il,td3'."""
    values = config.to_dict()
    for old, new in policy_names.RENAMED.items():
        if old in values and new not in values:
            values[new] = values.pop(old)
    planned = values.get("stages")
    if isinstance(planned, str) and any(old in planned.split(",") for old in policy_names.RENAMED):
        values["stages"] = ",".join(policy_names.current(s) for s in planned.split(","))
    return ml_collections.ConfigDict(values)


def latest_stage(workdir: str) -> str:
    """The last stage with a trained policy ('td3' or 'apg' after fine-tuning, else 'il')."""
    stages = trained_stages(workdir)
    if not stages:
        raise FileNotFoundError(
            f"checkpoint={workdir!r}: no checkpoint of any stage "
            f"({', '.join(policy_names.stages())}) under {stage_dir(workdir, '*')}"
        )
    planned = str(read_config(workdir).get("stages", ""))
    final = planned.split(",")[-1].strip()
    exported = not os.path.isdir(os.path.join(workdir, "checkpoints"))
    if (
        exported and final in policy_names.stages() and final not in stages
    ):  # not a training in progress
        raise FileNotFoundError(
            f"checkpoint={workdir!r}: an exported workdir of stages {planned} without "
            f"{policy_dir(workdir, final)}: it is incomplete; export it again, or name "
            f"the stage to evaluate (policy gnn_{stages[-1]})"
        )
    return stages[-1]


def save_policy(workdir: str, stage: str, params: Any, record: dict) -> None:
    """Writes `policies/<stage>/{params,record.json}` of an exported workdir (OSError in
    one line if it cannot: a full disk)."""
    where = os.path.join(policy_dir(workdir, stage), "params")
    with _written(f"exported policy {where}", f"{where}*", "free space and export again"):
        checkpointer = ocp.StandardCheckpointer()
        checkpointer.save(where, params)
        checkpointer.wait_until_finished()
    with workdirs.atomic_write(os.path.join(policy_dir(workdir, stage), "record.json")) as f:
        json.dump(record, f)


def restore_policy(workdir: str, stage: str, like: Any) -> tuple[Any, dict]:
    """(params shaped like the pytree `like`, record) of `stage`'s exported policy.
    ValueError in one line naming what is damaged or does not fit."""
    where = os.path.join(policy_dir(workdir, stage), "params")
    try:
        with _quiet():
            params = ocp.StandardCheckpointer().restore(where, _target(like))
    except Exception as error:  # noqa: BLE001 — orbax raises a zoo of types on bad files
        reason = _damage(where, error)
        if _does_not_fit(error) and reason == _first_line(error):
            raise ValueError(
                f"exported policy {where}: does not fit this version's actor "
                f"({_misfit(error)}); it was exported by another version or config"
            ) from None
        raise ValueError(
            f"exported policy {where}: unreadable ({reason}); export it again from its "
            f"training workdir"
        ) from None
    path = os.path.join(policy_dir(workdir, stage), "record.json")
    try:
        with open(path) as f:
            return params, json.load(f)
    except (OSError, ValueError) as error:
        raise ValueError(
            f"{path}: unreadable ({_first_line(error)}); export it again from its training workdir"
        ) from None
