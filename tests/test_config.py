"""SEARLConfig: paper defaults, flat keywords, round trips and clear errors."""

from __future__ import annotations

import json

import pytest

from autorl_gym import SEARLEnv
from autorl_gym.algorithms.td3 import TD3Config
from autorl_gym.config import MutationConfig, PopulationConfig, RunConfig, SEARLConfig


def test_defaults_match_the_paper():
    """Paper table F (TD3 case study) and appendix A."""
    cfg = SEARLConfig()
    r, p, m, t = cfg.run, cfg.population, cfg.mutation, cfg.td3
    assert r.budget == 2_000_000
    assert r.replay_capacity == 1_000_000
    assert r.min_eval_steps == 250
    assert r.train_fraction == 0.5
    assert r.min_train_steps == 250
    assert p.population_size == 20
    assert p.tournament_size is None and p.tournament_k == 3  # 3 effective
    assert p.hidden_sizes == (128,)
    assert p.activation == "relu"
    assert p.layer_norm is True
    assert p.actor_lr == 1e-3 and p.critic_lr == 1e-3
    assert p.max_layers == 3 and p.max_units == 500
    assert p.mutate_elite is True
    assert m.new_layer_prob == 0.2
    assert m.new_node_choices == (16, 32, 64)
    assert m.gaussian_std == 0.1 and m.gaussian_fraction == 0.1
    assert m.super_mutation_prob == 0.05 and m.super_mutation_std == 10.0
    assert m.reset_prob == 0.05 and m.weight_clip == 1e6
    assert m.lr_factors == (0.8, 1.2)
    assert (m.lr_min, m.lr_max) == (1e-5, 5e-3)
    assert t.gamma == 0.99 and t.tau == 0.005
    assert t.policy_noise == 0.2 and t.noise_clip == 0.5
    assert t.policy_delay == 2 and t.batch_size == 100
    cfg.validate()  # the defaults are valid


def test_tournament_k_is_capped_by_small_populations():
    assert SEARLConfig.from_kwargs(population_size=2).population.tournament_k == 2
    assert SEARLConfig.from_kwargs(population_size=3).population.tournament_k == 3
    assert SEARLConfig.from_kwargs(population_size=10, tournament_size=5).population.tournament_k == 5


def test_from_kwargs_sets_fields_in_every_section():
    cfg = SEARLConfig.from_kwargs(
        task="HalfCheetah-v5", population_size=4, new_layer_prob=0.5, gamma=0.9, hidden_sizes=[64, 32], budget=10_000
    )
    assert cfg.run.task == "HalfCheetah-v5" and cfg.run.budget == 10_000
    assert cfg.population.population_size == 4
    assert cfg.population.hidden_sizes == (64, 32)  # lists become tuples
    assert cfg.mutation.new_layer_prob == 0.5
    assert cfg.td3.gamma == 0.9
    # the rest stays at the defaults
    assert cfg.td3.tau == 0.005 and cfg.population.actor_lr == 1e-3


def test_from_kwargs_does_not_modify_its_base():
    base = SEARLConfig.from_kwargs(population_size=5)
    derived = SEARLConfig.from_kwargs(base, population_size=7)
    assert base.population.population_size == 5
    assert derived.population.population_size == 7
    from_dict = SEARLConfig.from_kwargs(base.to_dict(), gamma=0.5)
    assert from_dict.population.population_size == 5 and from_dict.td3.gamma == 0.5


def test_field_names_are_unique_across_sections():
    import dataclasses

    from autorl_gym.config import SECTIONS

    core = {"run": RunConfig, "population": PopulationConfig, "mutation": MutationConfig, "td3": TD3Config}
    assert core.items() <= SECTIONS.items()
    names = [f.name for klass in SECTIONS.values() for f in dataclasses.fields(klass)]
    assert len(names) == len(set(names))
    assert set(SEARLConfig.field_sections()) == set(names)


@pytest.mark.parametrize(
    "key,suggestion",
    [
        ("populaton_size", "population_size"),
        ("gama", "gamma"),
        ("tournament", "tournament_size"),
        ("hidden_size", "hidden_sizes"),
    ],
)
def test_unknown_key_suggests_the_nearest(key, suggestion):
    with pytest.raises(TypeError) as err:
        SEARLConfig.from_kwargs(**{key: 1})
    msg = str(err.value)
    assert repr(key) in msg
    assert "did you mean" in msg and repr(suggestion) in msg


def test_unknown_key_without_close_match_lists_valid_names():
    with pytest.raises(TypeError) as err:
        SEARLConfig.from_kwargs(zzzqqq=1)
    assert "'zzzqqq'" in str(err.value) and "population_size" in str(err.value)


def test_from_dict_rejects_unknown_sections_and_keys():
    with pytest.raises(TypeError, match="did you mean 'run'"):
        SEARLConfig.from_dict({"rn": {}})
    with pytest.raises(TypeError, match="did you mean 'gamma'"):
        SEARLConfig.from_dict({"td3": {"gamm": 0.9}})
    with pytest.raises(TypeError, match="td3"):
        SEARLConfig.from_dict({"td3": [1, 2]})


def test_to_dict_from_dict_round_trip():
    cfg = SEARLConfig.from_kwargs(
        task="Hopper-v5", population_size=6, tournament_size=4, hidden_sizes=[32, 16], lr_factors=[0.5, 2.0], tau=0.01
    )
    data = cfg.to_dict()
    assert {"run", "population", "mutation", "td3"} <= set(data)
    assert data["population"]["hidden_sizes"] == [32, 16]  # plain lists, YAML/JSON-friendly
    again = SEARLConfig.from_dict(json.loads(json.dumps(data)))
    assert again == cfg
    assert again.to_dict() == data
    assert SEARLConfig.from_dict(SEARLConfig().to_dict()) == SEARLConfig()


def test_partial_dict_keeps_defaults():
    cfg = SEARLConfig.from_dict({"population": {"population_size": 3}})
    assert cfg.population.population_size == 3
    assert cfg.run == RunConfig() and cfg.td3 == TD3Config()


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        (dict(population_size=1), "population_size=1"),
        (dict(population_size=4, tournament_size=5), "tournament_size=5"),
        (dict(tournament_size=0), "tournament_size=0"),
        (dict(budget=-5), "budget=-5"),
        (dict(budget=0), "budget=0"),
        (dict(population_size=4, min_eval_steps=250, budget=999), "budget=999"),  # < one generation (1000)
        (dict(min_eval_steps=0), "min_eval_steps=0"),
        (dict(train_fraction=-0.5), "train_fraction=-0.5"),
        (dict(gamma=1.5), "gamma=1.5"),
        (dict(tau=0.0), "tau=0.0"),
        (dict(batch_size=0), "batch_size=0"),
        (dict(policy_delay=0), "policy_delay=0"),
        (dict(activation="sigmoid"), "activation='sigmoid'"),
        (dict(reward="sparse"), "reward='sparse'"),
        (dict(trainer="magic"), "trainer='magic'"),
        (dict(hidden_sizes=[]), "hidden_sizes=[]"),
        (dict(hidden_sizes=[600]), "hidden_sizes=[600]"),
        (dict(hidden_sizes=[8, 8, 8, 8]), "hidden_sizes=[8, 8, 8, 8]"),
        (dict(actor_lr=0.1), "actor_lr=0.1"),
        (dict(critic_lr=1e-7), "critic_lr=1e-07"),
        (dict(new_layer_prob=1.5), "new_layer_prob=1.5"),
        (dict(new_layer_init="zeros"), "new_layer_init='zeros'"),
        (dict(new_node_choices=[]), "new_node_choices=()"),
        (dict(lr_factors=[0.8, -1.0]), "lr_factors=(0.8, -1.0)"),
        (dict(lr_min=1e-2), "lr_min=0.01"),
        (dict(algorithm="td3", replay_capacity=50), "replay_capacity=50"),
        (dict(exploration_noise=-0.1), "exploration_noise=-0.1"),
        (dict(super_mutation_prob=0.6, reset_prob=0.6), "reset_prob=0.6"),
        (dict(gamma=float("nan")), "gamma=nan"),
        (dict(task=""), "task=''"),
    ],
)
def test_bad_values_raise_value_error_with_the_value(kwargs, needle):
    with pytest.raises(ValueError) as err:
        SEARLConfig.from_kwargs(**kwargs)
    assert needle in str(err.value)


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        (dict(population_size="20"), "population_size='20'"),
        (dict(population_size=2.5), "population_size=2.5"),
        (dict(population_size=True), "population_size=True"),
        (dict(layer_norm=1), "layer_norm=1"),
        (dict(gamma="0.99"), "gamma='0.99'"),
        (dict(task=5), "task=5"),
        (dict(hidden_sizes=128), "hidden_sizes=128"),
        (dict(hidden_sizes="128"), "hidden_sizes='128'"),
        (dict(hidden_sizes=[64, "a"]), "hidden_sizes='a'"),
    ],
)
def test_wrong_types_raise_type_error_with_the_value(kwargs, needle):
    with pytest.raises(TypeError) as err:
        SEARLConfig.from_kwargs(**kwargs)
    assert needle in str(err.value)


def test_integral_floats_and_ints_are_coerced():
    cfg = SEARLConfig.from_kwargs(budget=1e5, gamma=1, population_size=4.0)
    assert cfg.run.budget == 100_000 and isinstance(cfg.run.budget, int)
    assert cfg.td3.gamma == 1.0 and isinstance(cfg.td3.gamma, float)
    assert cfg.population.population_size == 4 and isinstance(cfg.population.population_size, int)


def test_validate_catches_direct_mutation():
    cfg = SEARLConfig()
    cfg.population.population_size = 1
    with pytest.raises(ValueError, match="population_size=1"):
        cfg.validate()


def test_replay_capacity_is_checked_against_the_batch_size_of_the_runs_own_algorithm():
    """Regression: a TD3 run with a capacity of 100-127 was refused for DQN's batch of 128, and SAC's batch was
    not checked here but again when its run was built (with another message): one check, the run's algorithm's."""
    assert SEARLConfig.from_kwargs(algorithm="td3", replay_capacity=100).run.replay_capacity == 100
    for algorithm, capacity, batch in (("dqn", 100, 128), ("sac", 200, 256)):
        with pytest.raises(ValueError) as err:
            SEARLConfig.from_kwargs(algorithm=algorithm, replay_capacity=capacity)
        expected = f"invalid replay_capacity={capacity}: must be >= the batch size of {algorithm.upper()} ({batch})"
        assert str(err.value) == expected
    with pytest.raises(ValueError, match=r"replay_capacity=200: must be >= the batch size of SAC \(256\)"):
        SEARLEnv(task="Pendulum-v1", algorithm="sac", replay_capacity=200)


def test_replay_capacity_of_an_auto_algorithm_is_checked_when_the_task_resolves_it():
    """``algorithm="auto"``: the task's action space picks the algorithm, and its batch size is the bound."""
    SEARLEnv(task="Pendulum-v1", replay_capacity=100).close()  # TD3: batch 100
    with pytest.raises(ValueError) as err:
        SEARLEnv(task="CartPole-v1", replay_capacity=100)  # DQN: batch 128
    assert str(err.value) == "invalid replay_capacity=100: must be >= the batch size of DQN (128)"


def test_sac_alpha_lr_must_lie_within_the_learning_rate_bounds_the_observation_shows():
    """Regression: ``alpha_lr=0.01`` was accepted, and a SAC run's observation (log10 0.01 = -2) then lay outside its
    own ``alpha_lr`` Box ([log10 lr_min, log10 lr_max]). A TD3 run never reads it."""
    with pytest.raises(ValueError) as err:
        SEARLConfig.from_kwargs(algorithm="sac", alpha_lr=1e-2)
    assert str(err.value) == "invalid alpha_lr=0.01: must be within [lr_min, lr_max] = [1e-05, 0.005]"
    SEARLConfig.from_kwargs(algorithm="td3", lr_max=1e-4, actor_lr=1e-4, critic_lr=1e-4)  # alpha_lr 3e-4 unused
