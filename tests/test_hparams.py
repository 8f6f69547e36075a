"""Typed hyperparameters: every training field is checked up front, in one line naming the
field, the value and what is allowed; the configs' defaults are the dataclasses'."""

import dataclasses

import jax
import numpy as np
import pytest

from tiny_configs import tiny_config
from umpjax import training
from umpjax.configs import il, il_rl
from umpjax.learning import hparams, stages
from umpjax.learning.imitation.params import ILParams
from umpjax.learning.td3.params import TD3Params
from umpjax.policies import policy_names
from umpjax.policies.network_params import NetworkParams

# (field, bad value, what the message must say). Each case is one line naming the field.
BAD_TRAINING_FIELDS = [
    ("td3.ramp_epochs", 0, "td3.ramp_epochs=0: must be an integer >= 1"),
    ("td3.policy_delay", 0, "td3.policy_delay=0: must be an integer >= 1"),
    ("td3.policy_delay", 3, "td3.policy_delay=3: must be <= td3.updates_per_epoch=2"),
    ("td3.batch_size", 0, "td3.batch_size=0: must be an integer >= 1"),
    ("il.batch_size", 0, "il.batch_size=0: must be an integer >= 1"),
    ("il.updates_per_epoch", 0, "il.updates_per_epoch=0"),
    ("td3.updates_per_epoch", 0, "td3.updates_per_epoch=0"),
    ("il.learning_rate", float("nan"), "il.learning_rate=nan: must be a finite number in (0"),
    ("il.learning_rate", -1e-3, "il.learning_rate=-0.001"),
    ("il.learning_rate_final", float("inf"), "il.learning_rate_final=inf"),
    ("td3.critic_lr", float("nan"), "td3.critic_lr=nan"),
    ("td3.actor_lr_final", -1e-5, "td3.actor_lr_final=-1e-05"),
    ("td3.critic_lr_final", 0.0, "td3.critic_lr_final=0.0"),
    ("td3.buffer_size", 2, "td3.buffer_size=2: must be >= td3.batch_size=4"),
    ("il.buffer_size", 2, "il.buffer_size=2: must be >= il.batch_size=4"),
    ("td3.epochs", -1, "td3.epochs=-1: must be an integer >= 1"),
    ("td3.epochs", 0, "td3.epochs=0"),
    ("il.epochs", 0, "il.epochs=0: must be an integer >= 1"),  # not il.average_epochs
    ("il.trajectories", 0, "il.trajectories=0: must be an integer >= 1"),
    ("td3.trajectories", 0, "td3.trajectories=0"),
    ("il.average_epochs", 3, "il.average_epochs=3: must be between 1"),
    (
        "il.rollout_group",
        3,
        "il.rollout_group=3: must be 0 (all trajectories in one batch) or divide il.trajectories=2",
    ),
    ("il.expert_prob", 1.5, "il.expert_prob=1.5: must be a finite number in [0, 1]"),
    ("il.velocity_dropout", -0.1, "il.velocity_dropout=-0.1"),
    ("il.weight_decay", float("nan"), "il.weight_decay=nan"),
    ("td3.gamma", 0.0, "td3.gamma=0.0: must be a finite number in (0, 1]"),
    ("td3.tau", 2.0, "td3.tau=2.0"),
    ("td3.beta", 0.0, "td3.beta=0.0"),
    ("td3.alpha", -1.0, "td3.alpha=-1.0"),
    ("td3.explore_noise", float("nan"), "td3.explore_noise=nan"),
    ("td3.bc_weight", -1.0, "td3.bc_weight=-1.0"),
    ("td3.actor_frozen_epochs", -1, "td3.actor_frozen_epochs=-1: must be an integer >= 0"),
    ("apg.epochs", 0, "apg.epochs=0: must be an integer >= 1"),
    ("apg.learning_rate", float("nan"), "apg.learning_rate=nan"),
    ("apg.average_epochs", 3, "apg.average_epochs=3: must be between 1"),
    ("apg.temperature", 0.0, "apg.temperature=0.0"),
    ("apg.collision_weight", -1.0, "apg.collision_weight=-1.0"),
    ("eval_sims", 0, "eval_sims=0: must be an integer >= 1"),
    ("epochs_per_chunk", 0, "epochs_per_chunk=0"),
    (
        "seed",
        99999999999999999999,
        "seed=99999999999999999999: must be an integer between 0 and 4294967295",
    ),
    ("seed", -1, "seed=-1"),
    ("eval_seed", 2**32, "eval_seed=4294967296"),
    ("expert_warm_eps_start", 0.0, "expert_warm_eps_start=0.0"),
    ("stages", "il,ppo", "stages='il,ppo': unknown stage 'ppo'; allowed: il, td3, apg"),
    ("stages", "", "stages='': name at least one of il, td3, apg"),
    ("stages", "il,il", "stages='il,il': a value appears twice"),
    ("stages", "il,rl", "stages='il,rl': unknown stage 'rl', which is called 'td3'; allowed"),
    ("network.features", 0, "network.features=0: must be an integer >= 1"),
    ("network.num_layers", -2, "network.num_layers=-2"),
    ("world.n_agents", 1, "world.n_agents=1: must be an integer >= 2"),
    ("world.k", 6, "world.k=6: must be an integer with 1 <= k < n_agents=6"),
    ("world.comm_interval", 0.5, "world.comm_interval=0.5: training exchanges messages every"),
    ("world.scenario", "ring", "world.scenario='ring': unknown; allowed: uniform"),
    (
        "world.horizon",
        100_000_000,
        "world.horizon=100000000: must be an integer between 1 and 100000",
    ),
    ("world.dt", float("nan"), "world.dt=nan"),
    ("nagents", 5, "nagents: no such config field"),
    ("il.lr", 1e-3, "il.lr: no such config field"),
    ("world.nagents", 5, "world.nagents: no such config field"),
]


def with_field(config, field: str, value):
    """A copy of `config` with `field` ('td3.epochs', 'seed') set, or added if unknown."""
    config = config.copy_and_resolve_references()
    *blocks, name = field.split(".")
    holder = config
    for block in blocks:
        holder = holder[block]
    with holder.unlocked():
        if name in holder:
            holder[name] = None  # lift the field's type, to set any value
        holder[name] = value
    return config


@pytest.mark.parametrize(
    "field, value, message",
    BAD_TRAINING_FIELDS,
    ids=[f"{f}={v!r}" for f, v, _ in BAD_TRAINING_FIELDS],
)
def test_a_bad_training_field_is_one_line_naming_it(field, value, message):
    with pytest.raises(ValueError) as error:
        hparams.TrainingParams.from_config(with_field(tiny_config(), field, value))
    assert message in str(error.value) and "\n" not in str(error.value), str(error.value)


@pytest.mark.parametrize(
    "config",
    [
        il.get_config(),
        il.get_config("quick"),
        il_rl.get_config(),
        il_rl.get_config("quick"),
        tiny_config(),
    ],
    ids=["il", "il:quick", "il_rl", "il_rl:quick", "tiny"],
)
def test_the_shipped_configs_are_valid(config):
    params = hparams.TrainingParams.from_config(config)
    assert params.stages == tuple(config.stages.split(","))
    assert params.blocks["il"].epochs == config.il.epochs


def test_a_stage_needs_its_block():
    config = il.get_config()
    config.stages = "il,td3"
    with pytest.raises(ValueError, match="no 'td3' block"):
        hparams.TrainingParams.from_config(config)


def test_the_config_defaults_are_the_dataclass_defaults():
    config = il_rl.get_config()
    assert dict(config.il) == dataclasses.asdict(ILParams())
    assert dict(config.td3) == dataclasses.asdict(TD3Params())
    assert dict(config.network) == dataclasses.asdict(NetworkParams())
    run = hparams.RunParams.from_config(
        {
            k: config[k]
            for k in ("seed", "eval_sims", "eval_seed", "epochs_per_chunk", "expert_warm_eps_start")
        }
    )
    assert run == hparams.RunParams()


def test_a_block_from_an_older_version_takes_the_old_defaults():
    old = dict(tiny_config().il)
    for name in (
        "learning_rate_final",
        "velocity_dropout",
        "average_epochs",
        "rollout_group",
        "action_noise",
    ):
        del old[name]
    params = ILParams.from_config(old)
    assert params.learning_rate_final == params.learning_rate  # a constant rate back then
    assert (
        params.velocity_dropout,
        params.average_epochs,
        params.rollout_group,
        params.action_noise,
    ) == (0.0, 1, 0, 0.0)
    assert ILParams.from_config({**old, "epochs": 3.0}).epochs == 3  # JSON's 3.0


def test_every_stage_has_a_validated_block_and_registers_in_pipeline_order():
    # the order is that of the stages' PRNG keys (training.stage_key): it never changes
    assert tuple(stages.REGISTRY)[:3] == ("il", "td3", "apg")
    for name, spec in stages.REGISTRY.items():
        assert spec.name == spec.params.name == name
        assert spec.starts_from is None or spec.starts_from in stages.REGISTRY


def test_stage_keys_and_order_do_not_depend_on_the_order_of_registration():
    """Registering the stages in reverse (as reordered imports would) changes neither their
    pipeline order nor any stage's PRNG key."""
    saved = dict(stages.REGISTRY)
    learned = (dict(policy_names.LEARNED), dict(policy_names.STAGE_LABELS))
    keys = {name: training.stage_key(3, name) for name in saved}
    for index, name in enumerate(("il", "td3", "apg")):  # the keys trained numbers were made with
        np.testing.assert_array_equal(keys[name], jax.random.fold_in(jax.random.PRNGKey(3), index))
    try:
        stages.REGISTRY.clear()
        policy_names.LEARNED.clear()
        for spec in reversed(saved.values()):
            stages.register(spec)
        assert tuple(stages.REGISTRY) == tuple(saved) == tuple(policy_names.stages())
        for name, key in keys.items():
            np.testing.assert_array_equal(training.stage_key(3, name), key)
        with pytest.raises(ValueError, match="key_index=1 is stage 'td3'"):
            stages.register(saved["td3"]._replace(name="other"))
    finally:
        stages.REGISTRY.clear()
        stages.REGISTRY.update(saved)
        policy_names.LEARNED.clear()
        policy_names.LEARNED.update(learned[0])
        policy_names.STAGE_LABELS.update(learned[1])


def test_differences_name_the_changed_fields_of_trained_stages_only():
    old = hparams.TrainingParams.from_config(tiny_config())
    config = tiny_config()
    config.il.epochs, config.td3.epochs, config.stages = 3, 5, "il"
    new = hparams.TrainingParams.from_config(config)
    assert hparams.differences(old, new, ["il"]) == {"il.epochs": (2, 3)}
    assert hparams.differences(old, new, ["il", "td3"]) == {
        "il.epochs": (2, 3),
        "td3.epochs": (2, 5),
    }


def test_an_old_rl_block_on_a_command_line_is_refused_naming_td3():
    config = tiny_config()
    with config.unlocked():
        config.rl = config.td3
    with pytest.raises(ValueError, match=r"^rl: no such config block; the stage is called 'td3'"):
        hparams.TrainingParams.from_config(config)


@pytest.mark.parametrize("variant", ["", *il_rl.VARIANTS])
def test_every_shipped_variant_validates(variant):
    params = hparams.TrainingParams.from_config(il_rl.get_config(variant))
    free = variant in ("free", "shield", "fast", "td3")
    assert params.world.goal_sensing == ("free" if free else "nearest")
    shielded = variant in ("shield", "fast", "td3")
    assert params.network.shield_margin == (0.01 if shielded else 0.0)


def test_the_free_variant_is_wide_but_for_what_its_robots_observe():
    wide, free = (il_rl.get_config(v).to_dict() for v in ("wide", "free"))
    assert free["world"].pop("goal_sensing") == "free"
    assert wide["world"].pop("goal_sensing") == "nearest"
    assert free == wide


def test_the_shield_variant_is_free_with_the_shield_and_a_lighter_hinge():
    free, shielded = (il_rl.get_config(v).to_dict() for v in ("free", "shield"))
    assert shielded["network"].pop("shield_margin") == 0.01
    assert free["network"].pop("shield_margin") == 0.0
    assert (shielded["apg"].pop("collision_weight"), free["apg"].pop("collision_weight")) == (1, 8)
    assert free == shielded


def test_the_fast_variant_is_the_shield_on_a_short_clock():
    shielded, fast = (il_rl.get_config(v).to_dict() for v in ("shield", "fast"))
    for stage, epochs, averaged in (("il", (70, 20), (20, 7)), ("apg", (200, 40), (20, 10))):
        assert (shielded[stage].pop("epochs"), fast[stage].pop("epochs")) == epochs
        assert (shielded[stage].pop("average_epochs"), fast[stage].pop("average_epochs")) == (
            averaged
        )
    assert shielded == fast


def test_the_td3_variant_is_the_shield_fine_tuned_by_td3_with_an_n_step_target():
    shielded, td3 = (il_rl.get_config(v).to_dict() for v in ("shield", "td3"))
    assert (shielded.pop("stages"), td3.pop("stages")) == ("il,apg", "il,td3")
    for field, values in (("epochs", (40, 100)), ("n_step", (1, 20)), ("bc_weight", (1, 0.2))):
        assert (shielded["td3"].pop(field), td3["td3"].pop(field)) == values, field
    assert shielded == td3
