"""``controller="pb2"``: PB2's explore step (a time-varying GP bandit chooses the copies' learning-rate change)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from click.testing import CliRunner

pytest.importorskip("sklearn")

from agents import make_controller  # noqa: E402
from agents.pb2 import PB2Policy, TimeVaryingRBF  # noqa: E402
from autorl_gym import OPERATOR_CODES, SEARLEnv  # noqa: E402
from autorl_gym.app.cli import main  # noqa: E402
from tests.tiny import TINY_META_EPISODE  # noqa: E402

HP = OPERATOR_CODES["hyperparameter"]


def test_the_kernel_decays_with_time_and_its_gradient_is_the_numerical_one():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.integers(0, 5, 8), rng.random((8, 2))]).astype(float)
    kernel = TimeVaryingRBF(length_scale=0.4, epsilon=0.2)
    K, grad = kernel(X, eval_gradient=True)
    assert np.allclose(K, K.T) and np.all(np.linalg.eigvalsh(K) > -1e-10) and np.allclose(np.diag(K), 1.0)
    same_x = np.array([[0.0, 0.5, 0.5], [4.0, 0.5, 0.5]])
    assert kernel(same_x)[0, 1] == pytest.approx(0.8**2)  # (1 - eps)^(|dt| / 2) with dt = 4
    theta, h = kernel.theta, 1e-6
    for i in range(len(theta)):
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        numeric = (kernel.clone_with_theta(up)(X) - kernel.clone_with_theta(down)(X)) / (2 * h)
        np.testing.assert_allclose(grad[..., i], numeric, atol=1e-6)


def env(**overrides) -> SEARLEnv:
    return SEARLEnv(**{**TINY_META_EPISODE, "population_size": 4, **overrides})


def test_it_needs_argument_actions():
    with pytest.raises(ValueError, match="needs argument_actions=True"):
        PB2Policy(env())


def records(t_points, rng):
    """Offspring records of a synthetic task where a higher actor rate always gains: gain = 100 * log10(actor_lr)."""
    out = []
    for _ in range(t_points):
        actor, critic = 10 ** rng.uniform(-4.5, -2.5), 10 ** rng.uniform(-4.5, -2.5)
        out.append({"parent_fitness": 0.0, "fitness": 100 * np.log10(actor), "actor_lr": actor, "critic_lr": critic})
    return out


def test_copies_take_the_change_the_evidence_points_to_and_the_rest_noop():
    e = env(argument_actions=True)
    policy = PB2Policy(e, seed=0)
    rng = np.random.default_rng(1)
    obs = {"actor_lr": np.full(4, -3.0), "critic_lr": np.full(4, -3.0)}
    for _ in range(4):  # four generations of evidence
        action = policy(obs, {"records": records(4, rng), "selected": [0, 0, 1, 1]})
    pairs = action.reshape(-1, 2)
    assert pairs[0].tolist() == [0, 0] and pairs[2].tolist() == [0, 0]  # first copies continue
    assert pairs[1, 0] == HP and pairs[3, 0] == HP
    assert e.arguments["hyperparameter"][pairs[1, 1] - 1] == ("actor_lr", 1.2)  # the UCB's choice: raise it
    e.close()


def test_with_explore_operators_a_copy_draws_its_operator_and_the_gp_names_only_the_hyperparameter_bin():
    e = env(argument_actions=True, population_size=8)
    policy = PB2Policy(e, seed=0, operators=("activation", "architecture", "hyperparameter"))
    rng = np.random.default_rng(1)
    obs = {"actor_lr": np.full(8, -3.0), "critic_lr": np.full(8, -3.0)}
    seen, codes = [], set()
    for _ in range(12):
        pairs = policy(obs, {"records": records(8, rng), "selected": [0, 0, 0, 0, 1, 1, 1, 1]}).reshape(-1, 2)
        assert pairs[[0, 4]].tolist() == [[0, 0], [0, 0]]  # first copies continue
        copies = pairs[[1, 2, 3, 5, 6, 7]]
        assert set(copies[:, 0]) <= {OPERATOR_CODES[o] for o in ("activation", "architecture", "hyperparameter")}
        assert np.all(copies[copies[:, 0] != HP, 1] == 0)  # SEARL draws the others' argument
        seen += [e.arguments["hyperparameter"][b - 1] for b in copies[copies[:, 0] == HP, 1]]
        codes |= set(copies[:, 0].tolist())
    assert len(codes) == 3 and seen[-1] == ("actor_lr", 1.2)  # each drawn; the GP raises the rate that gains
    with pytest.raises(ValueError, match="'hyperparameter' in it"):
        PB2Policy(e, operators=("activation",))
    # all five, a run's default setting, is PB2's own default: the copies take the hyperparameter operator
    default = make_controller(
        "pb2", e, seed=0, operators=("noop", "gaussian", "activation", "architecture", "hyperparameter")
    )
    assert default.codes.tolist() == [HP]
    e.close()


def test_on_every_slot_it_is_uniform_searl_whose_learning_rate_changes_the_gp_chooses():
    from autorl_gym import OPERATORS

    e = env(argument_actions=True, population_size=8)
    policy = PB2Policy(e, seed=0, operators=OPERATORS, every_slot=True)
    obs = {"actor_lr": np.full(8, -3.0), "critic_lr": np.full(8, -3.0)}
    rng = np.random.default_rng(3)
    pairs = np.concatenate(
        [policy(obs, {"records": records(8, rng), "selected": [*range(8)]}).reshape(-1, 2) for _ in range(20)]
    )
    assert set(pairs[:, 0].tolist()) == set(range(5))  # no copies, yet every slot draws among all five
    assert np.all(pairs[pairs[:, 0] != HP, 1] == 0) and np.all(pairs[pairs[:, 0] == HP, 1] >= 1)
    e.close()


def test_before_enough_points_a_copy_draws_its_argument():
    e = env(argument_actions=True)
    policy = PB2Policy(e, seed=0)
    action = policy({"actor_lr": np.full(4, -3.0), "critic_lr": np.full(4, -3.0)}, {"selected": [0, 0, 0, 1]})
    pairs = action.reshape(-1, 2)
    assert pairs[:, 0].tolist() == [0, HP, HP, 0] and all(1 <= b <= 4 for b in pairs[1:3, 1])
    e.close()


def test_it_is_seeded_checkpointed_and_picklable():
    e = env(argument_actions=True)
    rng = np.random.default_rng(2)
    batches = [records(4, rng) for _ in range(6)]
    obs = {"actor_lr": np.full(4, -3.0), "critic_lr": np.full(4, -3.3)}

    def play(policy, start=0):
        return [policy(obs, {"records": b, "selected": [0, 0, 1, 1]}).tolist() for b in batches[start:]]

    a, b = PB2Policy(e, seed=5), PB2Policy(e, seed=5)
    assert play(a) == play(b)
    first = PB2Policy(e, seed=5)
    for batch in batches[:3]:
        first(obs, {"records": batch, "selected": [0, 0, 1, 1]})
    again = pickle.loads(pickle.dumps(first))
    restored = PB2Policy(e, seed=99)
    restored.load_state_dict(first.state_dict())
    assert play(first, 3) == play(again, 3) == play(restored, 3) == play(PB2Policy(e, seed=5))[3:]
    e.close()


def test_a_pb2_run_through_the_cli_resumes_exactly(tmp_path):
    args = ["--task", "Pendulum-v1", "--population-size", "4", "--hidden-sizes", "8", "--min-eval-steps", "50"]
    args += ["--train-fraction", "0.05", "--min-train-steps", "10", "--torch-threads", "1", "--verbosity", "quiet"]
    args += ["--test-episodes", "0", "--controller", "pb2", "--argument-actions", "--seed", "3"]
    straight = CliRunner().invoke(main, ["run", *args, "--budget", "4000", "--out", str(tmp_path / "a")])
    assert straight.exit_code == 0, straight.output
    split = CliRunner().invoke(main, ["run", *args, "--budget", "2000", "--out", str(tmp_path / "b")])
    assert split.exit_code == 0, split.output
    resumed = CliRunner().invoke(main, ["resume", str(tmp_path / "b"), "--budget", "4000"])
    assert resumed.exit_code == 0, resumed.output
    lineage = (tmp_path / "a" / "lineage.jsonl").read_text()
    assert lineage == (tmp_path / "b" / "lineage.jsonl").read_text()
    assert '"chosen": true' in lineage  # PB2 chose arguments


def test_the_factory_builds_it_only_on_an_argument_env():
    assert isinstance(make_controller("pb2", env(argument_actions=True), seed=0), PB2Policy)
    with pytest.raises(ValueError, match="argument_actions=True"):
        make_controller("pb2", env(), seed=0)


def test_a_benchmark_runs_pb2_and_a_pb2_factory_on_argument_envs(tmp_path):
    from autorl_gym import EXPLORE_OPERATORS
    from autorl_gym.app.benchmark import PB2Over, run_benchmark
    from tests.test_benchmark import TINY_SPEC

    candidates = {"pb2": "pb2", "pb2-explore": PB2Over(EXPLORE_OPERATORS)}  # the factory pickles for the workers
    runs = run_benchmark(candidates, tmp_path, TINY_SPEC, workers=2, progress=False)
    for name, allowed in (("pb2", {"noop", "hyperparameter"}), ("pb2-explore", {"noop", *EXPLORE_OPERATORS})):
        mine = [r for r in runs if r["controller"] == name]
        assert mine and all(r["generations"] >= 1 for r in mine)
        codes = {int(d[2]) for r in mine for d in r["decisions"]}  # one operator per slot, not the bins
        assert codes <= {OPERATOR_CODES[o] for o in allowed}


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_a_pb2_run_on_ray_workers_is_the_serial_run(tmp_path):
    pytest.importorskip("ray")
    from autorl_gym.app.runner import run_experiment
    from autorl_gym.config import SEARLConfig

    lineages = []
    for executor in ("serial", "ray"):
        cfg = SEARLConfig.from_kwargs(
            **{**TINY_META_EPISODE, "population_size": 4, "budget": 2500},
            controller="pb2",
            argument_actions=True,
            executor=executor,
            num_workers=2,
            trainer="sequential",
            evaluator="sequential",
            test_episodes=0,
            verbosity="quiet",
            out=str(tmp_path / executor),
        )
        run_experiment(cfg)
        lineages.append((tmp_path / executor / "lineage.jsonl").read_text())
    assert lineages[0] == lineages[1]
