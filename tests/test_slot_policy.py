"""The learned controller shared by every slot: features, acting, save/load, the update, training, packaging."""

import json

import numpy as np
import pytest
import torch

from agents import PACKAGED_LEARNED, SlotPolicy, make_controller, train_slot_policy
from agents.slot_policy import copy_flags
from agents.training.slot_policy import (
    imitate,
    lineage_credit,
    pbt_targets,
    policy_update,
    round_batch,
    run_batch,
)
from autorl_gym import SEARLEnv
from tests.tiny import TINY_DQN, stopped_and_resumed, tiny

SETTINGS = tiny(population_size=3, budget=1500)


def test_an_untrained_policy_is_near_uniform_and_acts_on_any_population_size():
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    obs, info = env.reset(seed=0)
    features = policy.features(obs)
    assert features.shape == (3, features.shape[1]) and torch.all(features.abs() <= 5)
    probs = torch.softmax(policy.logits(obs), -1)
    assert probs.shape == (3, 5) and torch.allclose(probs, torch.full((3, 5), 0.2), atol=0.02)
    assert env.action_space.contains(policy(obs, info))
    larger = SEARLEnv(**{**SETTINGS, "population_size": 5})
    policy.check_env(larger)  # the same weights serve five slots
    big_obs, big_info = larger.reset(seed=0)
    assert larger.action_space.contains(policy(big_obs, big_info))
    batch = {k: np.stack([v, v]) for k, v in obs.items()}  # a vector env's batch of two runs
    assert policy.act(batch).shape == (2, 3)
    torch.testing.assert_close(policy.logits(batch)[1], policy.logits(obs))
    env.close()
    larger.close()


def test_one_slots_features_do_not_depend_on_the_others():
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    obs, _ = env.reset(seed=0)
    changed = {k: v.copy() for k, v in obs.items()}
    changed["age"][1:] += 7
    changed["last_operator"][1:] = 3
    torch.testing.assert_close(policy.features(changed)[0], policy.features(obs)[0])
    assert not torch.equal(policy.features(changed)[1], policy.features(obs)[1])
    env.close()


def test_the_copy_flag_marks_selections_extra_copies_and_cloning_pbts_rule_acts_like_it():
    assert copy_flags({"selected": [2, 2, 0]}, (3,)).tolist() == [False, True, False]
    assert copy_flags(None, (2, 3)).shape == (2, 3) and not copy_flags({}, (3,)).any()
    batch = copy_flags({"selected": np.array([[0, 0, 1], [1, 2, 2]])}, (2, 3))
    assert batch.tolist() == [[False, True, False], [False, False, True]]
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    obs, _ = env.reset(seed=0)
    infos = [{"selected": [0, 0, 0]}, {"selected": [0, 1, 2]}, {"selected": [1, 1, 0]}]
    features = torch.cat([policy.features(obs, info) for info in infos])
    copies = features[:, -1] > 0
    assert copies.tolist() == [False, True, True, False, False, False, False, True, False]
    targets = pbt_targets(copies, 5)
    torch.testing.assert_close(targets.sum(-1), torch.ones(9))
    imitate(policy, features, targets, steps=200, lr=1e-2)
    for info in infos:
        greedy = policy.act(obs, info, greedy=True)
        flags = copy_flags(info, (3,))
        assert np.all(greedy[~flags] == 0) and np.all(np.isin(greedy[flags], [2, 3, 4])), (info, greedy)
    env.close()


def test_save_and_load_round_trip_and_refuse_other_files(tmp_path):
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    policy.training = {"command": "x"}
    policy.save(tmp_path / "p")
    loaded = SlotPolicy.load(tmp_path / "p", seed=1)
    obs, _ = env.reset(seed=2)
    torch.testing.assert_close(loaded.logits(obs), policy.logits(obs))
    assert loaded.training == {"command": "x"} and loaded.hidden_sizes == (16,)
    with pytest.raises(ValueError, match="does not hold a saved SlotPolicy"):
        SlotPolicy.load(tmp_path)
    torch.save({"evil": object()}, tmp_path / "p" / "policy.pt")  # not tensors only: refused by weights_only
    with pytest.raises(ValueError, match="not a tensor-only file") as refused:
        SlotPolicy.load(tmp_path / "p")
    assert "\n" not in str(refused.value)
    policy.save(tmp_path / "p")
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    (tmp_path / "p" / "policy.json").write_text(json.dumps({**meta, "format": "other"}))
    with pytest.raises(ValueError, match="is not a"):
        SlotPolicy.load(tmp_path / "p")
    env.close()


def test_check_env_refuses_a_population_with_other_slot_features():
    td3 = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(td3.observation_space, td3.action_space, hidden_sizes=(8,), seed=0)
    dqn = SEARLEnv(**TINY_DQN)
    with pytest.raises(ValueError, match="slot features"):
        policy.check_env(dqn)
    td3.close()
    dqn.close()


def test_lineage_credit_follows_selections_copies():
    fitness = [np.array([1.0, 5.0, 3.0]), np.array([2.0, 9.0, np.nan]), np.array([4.0, 6.0, 7.0])]
    # after generation 0 slot 1's offspring fills slots 0 and 1, slot 0's fills slot 2; slot 2's dies out
    selected = [[1, 1, 0], [2, 1, 1], [0, 1, 2]]
    credit = lineage_credit(fitness, selected, horizon=2)
    # generation 0, slot 0 -> slot 2 in generation 1 -> slot 0 in generation 2: fitness 4
    # slot 1 -> slots 0, 1 -> slots 1, 2: max(6, 7); slot 2: extinct -> the worst of generation 2
    np.testing.assert_array_equal(credit[0], [4.0, 7.0, 4.0])
    # generation 1 (only one generation left): slot 0 extinct, slot 1 -> slots 1 and 2, slot 2 (NaN) -> slot 0
    np.testing.assert_array_equal(credit[1], [4.0, 7.0, 4.0])
    np.testing.assert_array_equal(credit[2], fitness[2])  # the last generation: the offspring's own fitness
    np.testing.assert_array_equal(lineage_credit(fitness, selected, horizon=0)[0], fitness[0])


def test_the_update_moves_probability_to_the_operator_with_the_larger_credit():
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    obs, _ = env.reset(seed=0)
    features = policy.features(obs)  # (3, F)
    steps = []
    for generation in range(3):  # the three slots try operators 0, 1, 2 in turn
        codes = np.array([[(generation + slot) % 3 for slot in range(3)]])  # one run
        fitness = np.where(codes == 2, 5.0, 1.0)  # operator 2's offspring are fitter
        steps.append((features[None], codes, fitness, np.array([[0, 1, 2]]), np.array([True])))
    batch_features, batch_actions, advantages = round_batch(steps, horizon=0)
    assert batch_features.shape[0] == 9 and torch.all(advantages[batch_actions == 2] > 0)
    assert torch.all(advantages[batch_actions != 2] < 0)
    before = torch.softmax(policy.logits(obs), -1)[:, 2]
    optimizer = torch.optim.Adam(policy.net.parameters(), lr=1e-2)
    policy_update(policy, optimizer, batch_features, batch_actions, advantages, epochs=5, clip=0.2, entropy_coef=0.0)
    after = torch.softmax(policy.logits(obs), -1)[:, 2]
    assert torch.all(after > before + 0.01)
    nothing = (features[None], np.zeros((1, 3), dtype=np.int64), np.full((1, 3), np.nan), np.zeros((1, 3), int))
    with pytest.raises(ValueError, match="no two decisions"):
        round_batch([(*nothing, np.array([True]))], horizon=0)
    env.close()


def test_run_credit_compares_each_run_with_the_other_run_of_its_seed():
    features = torch.arange(4 * 2 * 3, dtype=torch.float32).reshape(4, 2, 3)  # 4 runs, 2 slots, 3 features
    actions = np.array([[0, 1], [2, 3], [4, 0], [1, 2]])
    fitness, selected = np.zeros((4, 2)), np.zeros((4, 2), dtype=np.int64)
    steps = [
        (features, actions, fitness, selected, np.array([True, True, True, True])),
        (features + 100, actions, fitness, selected, np.array([True, False, True, True])),  # run 1 has ended
    ]
    seeds = [7, 7, 9, 9]
    feats, acts, advantage = run_batch(steps, np.array([10.0, 4.0, -1.0, -1.0]), seeds)
    # run 0 (two generations) beat its twin by 6, run 1 (one generation) lost by 6, the seed-9 pair tied
    assert feats.shape == (2 * 2 + 2 + 2 * 2 + 2 * 2, 3) and len(acts) == len(advantage) == 14
    np.testing.assert_array_equal(acts.numpy(), [0, 1, 0, 1, 2, 3, 4, 0, 4, 0, 1, 2, 1, 2])
    run_of = np.array([0, 0, 0, 0, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3])
    assert torch.all(advantage[run_of == 0] > 0) and torch.all(advantage[run_of == 1] < 0)
    assert torch.all(advantage[run_of >= 2] == 0)
    assert torch.equal(feats[4:6], features[1])  # run 1's only generation
    # a run without a twin has no baseline; none at all is one clear error
    _, _, lone = run_batch(steps, np.array([10.0, 4.0, -1.0, 3.0]), [7, 7, 9, 8])
    assert len(lone) == 6
    with pytest.raises(ValueError, match="no two runs of one seed"):
        run_batch(steps, np.zeros(4), [1, 2, 3, 4])


def test_training_runs_rounds_on_the_vector_env_and_changes_the_policy():
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(8,), seed=0)
    obs, _ = env.reset(seed=0)
    before = policy.logits(obs).clone()
    seen = []
    history = train_slot_policy(
        policy, ["Pendulum-v1"], rounds=1, settings=SETTINGS, num_envs=2, epochs=2, callback=seen.append
    )
    assert seen == history and len(history) == 1
    entry = history[0]
    assert entry["task"] == "Pendulum-v1" and len(entry["final_best"]) == 2 and entry["generations"] >= 1
    assert abs(sum(entry["operator_shares"]) - 1) < 1e-9 and policy.trained_episodes == 2
    assert not torch.equal(policy.logits(obs), before)
    with pytest.raises(ValueError, match="must be >= 1"):
        train_slot_policy(policy, ["Pendulum-v1"], rounds=0, settings=SETTINGS)
    with pytest.raises(ValueError, match="invalid credit='final'"):
        train_slot_policy(policy, ["Pendulum-v1"], rounds=1, settings=SETTINGS, credit="final")
    with pytest.raises(ValueError, match="num_envs must be even, got 3"):
        train_slot_policy(policy, ["Pendulum-v1"], rounds=1, settings=SETTINGS, num_envs=3, credit="run")
    env.close()


def test_training_with_the_run_credit_pairs_the_seeds_and_changes_the_policy():
    env = SEARLEnv(**SETTINGS)
    policy = SlotPolicy(env.observation_space, env.action_space, hidden_sizes=(8,), seed=1)
    obs, _ = env.reset(seed=0)
    before = policy.logits(obs).clone()
    (entry,) = train_slot_policy(policy, ["Pendulum-v1"], 1, SETTINGS, num_envs=2, epochs=2, credit="run")
    assert entry["seeds"][0] == entry["seeds"][1]  # one start population, two runs
    assert entry["final_best"][0] != entry["final_best"][1]  # their sampled operators made them differ
    assert not torch.equal(policy.logits(obs), before)
    env.close()


def test_the_packaged_learned_controller_loads_without_a_path_and_records_its_training():
    env = SEARLEnv(**tiny(population_size=10))  # trained on 4 members, it acts on 10
    policy = make_controller("learned", env, seed=0)
    assert isinstance(policy, SlotPolicy)
    obs, info = env.reset(seed=0)
    assert env.action_space.contains(policy(obs, info))
    training = json.loads((PACKAGED_LEARNED / "policy.json").read_text())["training"]
    assert training["command"].startswith("python benchmarks/train_slot_policy.py")
    assert training["tasks"] and training["rounds_done"] >= 1
    dqn = SEARLEnv(**TINY_DQN)
    with pytest.raises(ValueError, match="packaged learned controller does not fit"):
        make_controller("learned", dqn)
    env.close()
    dqn.close()


ARGUMENT_SETTINGS = {**SETTINGS, "argument_actions": True}


def argument_policy(env, seed=0, hidden_sizes=(16,)):
    return SlotPolicy(env.observation_space, env.action_space, hidden_sizes, seed=seed, arguments=env.arguments)


def test_a_policy_that_names_arguments_starts_near_uniform_and_its_actions_apply_the_named_arguments():
    env = SEARLEnv(**ARGUMENT_SETTINGS)
    policy = argument_policy(env)
    assert policy.argument_counts == [0, 5, 3, 4, 4] and "arguments=True" in repr(policy)
    obs, info = env.reset(seed=0)
    scores = policy.net(policy.features(obs, info))
    assert scores.shape == (3, 5 + 16)
    torch.testing.assert_close(torch.softmax(policy.logits(obs), -1), torch.full((3, 5), 0.2), atol=0.02, rtol=0)
    # untrained: log p(operator) + log p(argument | operator) is near -log 5 - log(count); the entropy near its max
    decisions = torch.tensor([[0, 0], [1, 5], [4, 2]])
    expected = -np.log(5) - np.log([1, 5, 4])
    np.testing.assert_allclose(policy.log_prob(scores, decisions).detach().numpy(), expected, atol=0.05)
    most = np.log(5) + np.mean([0, *np.log([5, 3, 4, 4])])
    assert abs(float(policy.entropy(scores.detach())) - most) < 0.01
    for _ in range(3):
        decisions = policy.choose(policy.net(policy.features(obs, info)))
        action = policy(obs, info)
        assert decisions.shape == (3, 2) and action.shape == (6,) and env.action_space.contains(action)
        obs, _, terminated, _, info = env.step(action)
        pairs = action.reshape(3, 2)
        for record in info["records"]:
            code, bin_ = pairs[record["slot"]]
            if code == 0:
                assert bin_ == 0 and record["operator"] == "noop"
                continue
            assert 1 <= bin_ <= policy.argument_counts[code] and record["argument"]["chosen"] is True
            named = env.arguments[record["operator"]][bin_ - 1]
            if record["operator"] == "hyperparameter":
                assert (record["argument"]["name"], record["argument"]["factor"]) == named
            elif record["operator"] == "gaussian":
                assert record["argument"]["strength"] == named
        if terminated:
            break
    batch = {k: np.stack([v, v]) for k, v in obs.items()}  # a vector env's batch of two runs
    assert policy.act(batch).shape == (2, 6)
    env.close()


def test_greedy_arguments_and_the_update_moves_probability_to_the_better_argument():
    env = SEARLEnv(**ARGUMENT_SETTINGS)
    policy = argument_policy(env)
    obs, info = env.reset(seed=0)
    features = policy.features(obs, info).repeat(4, 1)  # 12 decisions: hyperparameter with bins 1..4, 3 each
    decisions = torch.tensor([[4, 1 + k % 4] for k in range(12)])
    advantages = torch.where(decisions[:, 1] == 3, 1.0, -1.0 / 3)  # bin 3 (critic x0.8) paid
    before = torch.softmax(policy.net(features)[:, 5 + 5 + 3 + 4 :], -1)[:, 2].detach()
    optimizer = torch.optim.Adam(policy.net.parameters(), lr=1e-2)
    policy_update(policy, optimizer, features, decisions, advantages, epochs=10, clip=0.2, entropy_coef=0.0)
    after = torch.softmax(policy.net(features)[:, 5 + 5 + 3 + 4 :], -1)[:, 2].detach()
    assert torch.all(after > before + 0.05)
    greedy = policy.choose(policy.net(features), greedy=True)
    assert np.all(greedy[greedy[:, 0] == 4, 1] == 3) and np.all(greedy[greedy[:, 0] == 0, 1] == 0)
    env.close()


def test_a_policy_that_names_arguments_saves_loads_and_fits_only_the_same_arguments(tmp_path):
    env = SEARLEnv(**ARGUMENT_SETTINGS)
    policy = argument_policy(env)
    policy.save(tmp_path / "p")
    loaded = SlotPolicy.load(tmp_path / "p", seed=1)
    obs, info = env.reset(seed=2)
    assert loaded.arguments == policy.arguments and loaded.argument_counts == policy.argument_counts
    torch.testing.assert_close(loaded.net(loaded.features(obs)), policy.net(policy.features(obs)))
    assert isinstance(make_controller("learned", env, seed=0, learned=str(tmp_path / "p")), SlotPolicy)
    operators_only = SEARLEnv(**SETTINGS)
    with pytest.raises(ValueError, match="needs argument_actions=True"):
        make_controller("learned", operators_only, learned=str(tmp_path / "p"))
    fewer = SEARLEnv(**{**ARGUMENT_SETTINGS, "new_node_choices": (16, 32)})  # architecture: 3 arguments, not 4
    with pytest.raises(ValueError, match="arguments differ from the policy's for architecture"):
        make_controller("learned", fewer, learned=str(tmp_path / "p"))
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    bad = {**meta, "arguments": {"noop": [], "gaussian": [1.0]}}
    (tmp_path / "p" / "policy.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="must map each operator"):
        SlotPolicy.load(tmp_path / "p")
    grown = {**meta, "arguments": {**meta["arguments"], "gaussian": [1.0] * 9}}  # more than policy.pt was made for
    (tmp_path / "p" / "policy.json").write_text(json.dumps(grown))
    with pytest.raises(ValueError, match=r"'out.weight' is \[21, 16\], policy.json declares \[25, 16\]"):
        SlotPolicy.load(tmp_path / "p")
    for e in (env, operators_only, fewer):
        e.close()


def test_an_operator_only_learned_controller_on_argument_actions_leaves_every_argument_to_searl(tmp_path):
    operators_only = SEARLEnv(**SETTINGS)
    SlotPolicy(operators_only.observation_space, operators_only.action_space, (8,), seed=0).save(tmp_path / "p")
    env = SEARLEnv(**ARGUMENT_SETTINGS)
    policy = make_controller("learned", env, seed=0, learned=str(tmp_path / "p"))
    obs, info = env.reset(seed=0)
    action = policy(obs, info)
    assert env.action_space.contains(action) and np.all(action[1::2] == 0)
    plain = make_controller("learned", operators_only, seed=0, learned=str(tmp_path / "p"))
    plain_obs, plain_info = operators_only.reset(seed=0)
    np.testing.assert_array_equal(action[0::2], plain(plain_obs, plain_info))  # the same operators as without
    env.close()
    operators_only.close()


def test_training_with_argument_actions_records_each_operators_argument_shares():
    env = SEARLEnv(**ARGUMENT_SETTINGS)
    policy = argument_policy(env, hidden_sizes=(8,))
    obs, _ = env.reset(seed=0)
    before = policy.net(policy.features(obs)).detach().clone()
    (entry,) = train_slot_policy(policy, ["Pendulum-v1"], 1, ARGUMENT_SETTINGS, num_envs=2, epochs=2, credit="run")
    assert set(entry["argument_shares"]) == {"gaussian", "activation", "architecture", "hyperparameter"}
    for name, shares in entry["argument_shares"].items():
        assert not shares or abs(sum(shares) - 1) < 1e-9, name
    assert not torch.equal(policy.net(policy.features(obs)).detach(), before)
    with pytest.raises(ValueError, match="needs argument_actions=True"):
        train_slot_policy(policy, ["Pendulum-v1"], 1, SETTINGS, num_envs=2)
    env.close()


def test_a_saved_policy_that_names_arguments_runs_through_the_cli_and_the_benchmark(tmp_path):
    from click.testing import CliRunner

    from autorl_gym.app.benchmark import SavedController, run_benchmark
    from autorl_gym.app.cli import main
    from tests.test_benchmark import TINY_SPEC

    env = SEARLEnv(**{**TINY_SPEC.settings, "task": TINY_SPEC.test_tasks[0], "argument_actions": True})
    argument_policy(env, hidden_sizes=(8,)).save(tmp_path / "p")
    env.close()
    args = ["run", "--task", "Pendulum-v1", "--population-size", "2", "--hidden-sizes", "8", "--min-eval-steps", "50"]
    args += ["--budget", "1500", "--train-fraction", "0.05", "--min-train-steps", "10", "--torch-threads", "1"]
    args += ["--verbosity", "quiet", "--test-episodes", "0", "--controller", "learned"]
    args += ["--controller-path", str(tmp_path / "p")]
    refused = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "no")])
    assert refused.exit_code != 0 and "needs argument_actions=True" in refused.output
    assert not (tmp_path / "no").exists()
    ran = CliRunner().invoke(main, [*args, "--argument-actions", "--out", str(tmp_path / "yes")])
    assert ran.exit_code == 0, ran.output
    assert '"chosen": true' in (tmp_path / "yes" / "lineage.jsonl").read_text()
    factory = SavedController(str(tmp_path / "p"))
    assert factory.argument_actions and not SavedController(str(PACKAGED_LEARNED)).argument_actions
    runs = run_benchmark({"mine": factory}, tmp_path / "bench", TINY_SPEC, workers=1, progress=False)
    mine = [r for r in runs if r["controller"] == "mine"]
    assert mine and all(0 <= d[2] < 5 for r in mine for d in r["decisions"])  # one operator per slot, not bins


def test_a_stopped_run_of_the_packaged_learned_controller_resumes_exactly(tmp_path):
    settings = tiny(population_size=3, budget=3000, seed=3, controller="learned")
    resumed, straight = stopped_and_resumed(tmp_path, **settings)  # the sampling generator is checkpointed
    assert len(straight) >= 3 and resumed == straight
