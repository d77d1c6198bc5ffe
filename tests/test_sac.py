"""SAC, the third algorithm: its update against a hand-computed case, the stacked backend against the reference,
the operators, exact resume, the agent a user takes home, every method and the Ray executor, at tiny sizes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tiny import tiny

import autorl_gym
from autorl_gym import SEARLEnv
from autorl_gym.algorithms import get_algorithm
from autorl_gym.algorithms.sac import (
    FusedSACTrainer,
    SACAgent,
    SACConfig,
    SequentialSACTrainer,
    StackedSACTrainer,
    sac_update,
    squashed_sample,
)
from autorl_gym.app.runner import run_experiment
from autorl_gym.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from autorl_gym.config import MutationConfig, SEARLConfig
from autorl_gym.mutation import mutate_gaussian
from autorl_gym.replay import ReplayMemory
from autorl_gym.searl import SEARL

LOW, HIGH = np.array([-2.0, 0.0], dtype=np.float32), np.array([2.0, 1.0], dtype=np.float32)
TINY_SAC = tiny(algorithm="sac", population_size=3, budget=3000, sac_batch_size=32)


def agent(seed: int = 0, hidden=(16,), **kwargs) -> SACAgent:
    return SACAgent(3, LOW, HIGH, list(hidden), generator=torch.Generator().manual_seed(seed), **kwargs)


def replay(n: int = 500, seed: int = 0) -> ReplayMemory:
    rng = np.random.default_rng(seed)
    memory = ReplayMemory(1000, (3,), (2,))
    memory.add(rng.normal(size=(n, 3)), rng.uniform(LOW, HIGH, size=(n, 2)), rng.normal(size=n),
               rng.normal(size=(n, 3)), (rng.random(n) < 0.1).astype(np.float32))  # fmt: skip
    return memory


def test_the_squashed_log_probability_is_the_tanh_transformed_gaussians():
    out = torch.randn(64, 4, generator=torch.Generator().manual_seed(0))
    eps = torch.randn(64, 2, generator=torch.Generator().manual_seed(1))
    squashed, log_prob = squashed_sample(out, eps)
    mean, log_std = out[:, :2], out[:, 2:].clamp(-20, 2)
    u = mean + log_std.exp() * eps
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()), [torch.distributions.TanhTransform()]
    )
    torch.testing.assert_close(squashed, torch.tanh(u))
    inside = (torch.tanh(u).abs() < 0.999).all(-1)  # where atanh is exact in float32
    reference = dist.log_prob(torch.tanh(u)).sum(-1)
    torch.testing.assert_close(log_prob[inside], reference[inside], atol=2e-3, rtol=1e-3)  # the 1e-6 inside the log
    assert inside.sum() > 40


def test_one_update_matches_a_hand_computed_case():
    """One SAC step, computed by hand from the same networks: the entropy coefficient moves by exactly its
    learning rate against its gradient's sign (Adam's first step), the losses are the SAC v2 formulas."""
    cfg = SACConfig(sac_batch_size=8, sac_gamma=0.9)
    a = agent(alpha_lr=1e-3, log_alpha=math.log(0.5))
    batch = {k: torch.as_tensor(v) for k, v in replay(50).gather(np.arange(8)).items()}
    noise = torch.randn(8, 4, generator=torch.Generator().manual_seed(2))
    before = {name: SACAgent.from_state(a.state()) for name in ("copy",)}["copy"]
    learner = a.make_learner()
    critic_loss, actor_loss = sac_update(learner, batch, cfg, noise)

    b = before  # the hand computation, on an untouched copy
    eps_pi, eps_next = noise[:, :2], noise[:, 2:]
    scale, bias = b.action_scale, b.action_bias

    def sample(obs, eps):
        out = b.actor(obs)
        mean, log_std = out[:, :2], out[:, 2:].clamp(-20, 2)
        u = mean + log_std.exp() * eps
        normal = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1)
        return torch.tanh(u), normal - torch.log(1 - torch.tanh(u) ** 2 + 1e-6).sum(-1)

    with torch.no_grad():
        pi, log_prob = sample(batch["obs"], eps_pi)
        grad_log_alpha = -(log_prob - 2.0).mean()  # d/d log_alpha of -(log_alpha (log_prob + target)), target -2
        alpha = 0.5
        nxt, nxt_logp = sample(batch["next_obs"], eps_next)
        nxt_in = torch.cat([batch["next_obs"], nxt * scale + bias], -1)
        next_q = torch.min(b.critic_1(nxt_in), b.critic_2(nxt_in)).squeeze(-1) - alpha * nxt_logp
        target = batch["rewards"] + 0.9 * (1 - batch["terminated"]) * next_q
        q_in = torch.cat([batch["obs"], batch["actions"]], -1)
        q1, q2 = b.critic_1(q_in).squeeze(-1), b.critic_2(q_in).squeeze(-1)
        expected_critic = 0.5 * (((q1 - target) ** 2).mean() + ((q2 - target) ** 2).mean())
    assert float(a.log_alpha.detach()) == pytest.approx(math.log(0.5) - 1e-3 * math.copysign(1, float(grad_log_alpha)))
    assert float(critic_loss) == pytest.approx(float(expected_critic), rel=1e-5)
    assert math.isfinite(float(actor_loss))
    # the targets moved by tau towards the updated critics; the actor changed
    assert not torch.equal(a.actor.out.weight, b.actor.out.weight)


def test_the_stacked_backend_equals_the_reference():
    cfg = SACConfig(sac_batch_size=16)
    memory = replay()
    make = [dict(actor_lr=1e-3, critic_lr=2e-3, alpha_lr=3e-4), dict(actor_lr=5e-4, critic_lr=1e-3, alpha_lr=1e-3),
            dict(actor_lr=2e-3, critic_lr=5e-4, alpha_lr=2e-4, log_alpha=-1.0)]  # fmt: skip
    reference = [agent(i, **k) for i, k in enumerate(make)]
    stacked = [agent(i, **k) for i, k in enumerate(make)]
    got = StackedSACTrainer(cfg, max_width=None).train(stacked, memory, 25, [1, 2, 3])
    want = SequentialSACTrainer(cfg).train(reference, memory, 25, [1, 2, 3])
    for s, r, g, w in zip(stacked, reference, got, want):
        for name in ("actor", "critic_1", "critic_2"):
            for p, q in zip(s.networks[name].parameters(), r.networks[name].parameters()):
                torch.testing.assert_close(p, q, atol=2e-5, rtol=1e-4)
        assert float(s.log_alpha) == pytest.approx(float(r.log_alpha), abs=1e-6)
        assert g.value_loss == pytest.approx(w.value_loss, rel=1e-4) and g.steps == w.steps == 25


def assert_trained_alike(got_agents, want_agents, got, want, steps):
    for s, r, g, w in zip(got_agents, want_agents, got, want):
        for name in ("actor", "critic_1", "critic_2"):
            for p, q in zip(s.networks[name].parameters(), r.networks[name].parameters()):
                torch.testing.assert_close(p, q, atol=2e-5, rtol=1e-4)
        assert float(s.log_alpha) == pytest.approx(float(r.log_alpha), abs=1e-6)
        assert g.value_loss == pytest.approx(w.value_loss, rel=1e-4)
        assert g.actor_loss == pytest.approx(w.actor_loss, rel=1e-4, abs=1e-5)
        assert g.steps == w.steps == steps and not g.diverged


@pytest.mark.parametrize("layer_norm", [True, False])
def test_the_fused_backend_equals_the_reference(layer_norm):
    """Mixed widths (padding), every activation, two depths in one stack each and one member alone at its depth
    (a stack of one), against the reference member by member."""
    cfg = SACConfig(sac_batch_size=16)
    memory = replay()
    make = [dict(hidden=(16,), activation="relu", actor_lr=1e-3, critic_lr=2e-3, alpha_lr=3e-4),
            dict(hidden=(24,), activation="tanh", actor_lr=5e-4, critic_lr=1e-3, alpha_lr=1e-3),
            dict(hidden=(16,), activation="elu", actor_lr=2e-3, critic_lr=5e-4, alpha_lr=2e-4, log_alpha=-1.0),
            dict(hidden=(16, 8), activation="elu", actor_lr=1e-3, critic_lr=1e-3, alpha_lr=5e-4),
            dict(hidden=(8, 16), activation="relu", actor_lr=2e-3, critic_lr=2e-3, alpha_lr=1e-4),
            dict(hidden=(8, 8, 8), activation="tanh", actor_lr=1e-3, critic_lr=1e-3, alpha_lr=3e-4)]  # fmt: skip
    reference = [agent(i, layer_norm=layer_norm, **k) for i, k in enumerate(make)]
    fused = [agent(i, layer_norm=layer_norm, **k) for i, k in enumerate(make)]
    seeds = [1, 2, 3, 4, 5, 6]
    trainer = FusedSACTrainer(cfg, max_padding=None)
    assert sorted(len(c) for c in trainer.chunks(fused)) == [1, 2, 3]
    got = trainer.train(fused, memory, 25, seeds)
    want = SequentialSACTrainer(cfg).train(reference, memory, 25, seeds)
    assert_trained_alike(fused, reference, got, want, 25)


def test_the_fused_backend_equals_the_reference_where_the_log_std_clamp_and_a_q_tie_bite():
    """The clamp passes no gradient outside [-20, 2] and the smaller Q takes the actor's gradient, half each on a
    tie, as autograd: pushed there by hand (log_std biases past both bounds, critic 2 a copy of critic 1)."""
    cfg = SACConfig(sac_batch_size=16)
    memory = replay()

    def pushed(seed: int) -> SACAgent:
        a = agent(seed, hidden=(16,))
        with torch.no_grad():
            a.actor.out.bias[2:] = torch.tensor([5.0, -25.0])  # the log_std of action 0 above 2, of action 1 below -20
        a.critic_2.load_state_dict(a.critic_1.state_dict())
        return a

    reference, fused = [pushed(0), pushed(1)], [pushed(0), pushed(1)]
    got = FusedSACTrainer(cfg).train(fused, memory, 10, [1, 2])
    want = SequentialSACTrainer(cfg).train(reference, memory, 10, [1, 2])
    assert_trained_alike(fused, reference, got, want, 10)
    assert torch.equal(fused[0].actor.out.bias[2:], torch.tensor([5.0, -25.0]))  # no gradient reached them


def test_the_stacked_update_is_unchanged_without_a_retained_graph(monkeypatch):
    """The stacked update gives the same bits as when it kept every autograd graph (``retain_graph=True``, as its
    critic step did): no later gradient reads a freed graph."""
    cfg = SACConfig(sac_batch_size=16)
    memory = replay()
    grad = torch.autograd.grad
    results = []
    for retain in (False, True):
        if retain:  # every torch.autograd.grad call of the update keeps its graph
            monkeypatch.setattr(torch.autograd, "grad", lambda *a, **k: grad(*a, **{**k, "retain_graph": True}))
        agents = [agent(i, hidden=(16,)) for i in range(3)]
        stats = StackedSACTrainer(cfg, max_width=None).train(agents, memory, 20, [1, 2, 3])
        results.append((agents, stats))
    (plain, plain_stats), (retained, retained_stats) = results
    assert plain_stats == retained_stats
    for p, q in zip(plain, retained):
        assert torch.equal(p.log_alpha, q.log_alpha)
        for name in ("actor", "critic_1", "critic_2"):
            assert all(torch.equal(x, y) for x, y in zip(p.networks[name].parameters(), q.networks[name].parameters()))


def test_the_gaussian_operator_perturbs_the_actors_mean_and_log_std_rows_alone():
    """The actor's output layer holds the mean rows, then the log_std rows: the operator's entries fall on both
    (docs/algorithms.md, SAC), never on a bias, a LayerNorm or a critic."""
    rows_hit = set()
    for seed in range(40):
        a = agent(seed, hidden=(16,))
        before = copy_state(a)
        mutate_gaussian(a, np.random.default_rng(seed), MutationConfig())
        after = copy_state(a)
        changed = {name for name in before if not torch.equal(before[name], after[name])}
        assert changed and all(name.startswith("actor.") and name.endswith("weight") for name in changed)
        assert not any(".norms." in name for name in changed)
        out_changed = (before["actor.out.weight"] != after["actor.out.weight"]).any(dim=1)
        rows_hit.update(int(r) for r in torch.nonzero(out_changed).flatten())
    assert rows_hit == {0, 1, 2, 3}  # both mean rows (actions 0, 1) and both log_std rows


def copy_state(a: SACAgent) -> dict[str, torch.Tensor]:
    return {f"{net}.{k}": v.clone() for net, module in a.networks.items() for k, v in module.state_dict().items()}


def test_auto_keeps_td3_for_box_actions_and_sac_needs_them():
    assert SEARLEnv(task="Pendulum-v1", population_size=2).config.run.algorithm == "td3"
    with pytest.raises(ValueError, match="invalid algorithm='sac' for task 'CartPole-v1': SAC needs a continuous"):
        SEARLEnv(task="CartPole-v1", algorithm="sac", population_size=2)
    assert SEARLEnv(**TINY_SAC).trainer_backend == "fused"  # on the CPU, for a population and for one agent
    assert get_algorithm("sac").resolve_trainer("auto", "cpu", 1, False, keep_learner=False) == "fused"
    assert SEARLEnv(**{**TINY_SAC, "reset_learner": False}).trainer_backend == "sequential"
    with pytest.raises(ValueError, match="invalid trainer='fused' with reset_learner=False"):
        SEARLEnv(**{**TINY_SAC, "reset_learner": False, "trainer": "fused"})


def test_the_operators_act_on_sac_members_as_on_td3s():
    searl = SEARL(SEARLConfig.from_kwargs(**TINY_SAC), seed=0)
    searl.start()
    records = searl.mutate([3, 3, 3])  # architecture: actor and critics grown alike
    for member in searl.population:
        sizes = {tuple(net.hidden_sizes) for net in member.agent.networks.values()}
        assert len(sizes) == 1
    assert {r["operator"] for r in records} == {"architecture"}
    changed = set()
    for _ in range(20):  # the hyperparameter operator draws among the three rates
        changed.update(r["argument"]["name"] for r in searl.mutate([4, 4, 4]))
    assert changed == {"actor_lr", "critic_lr", "alpha_lr"}
    searl.close()


def test_a_sac_checkpoint_with_a_bad_entropy_coefficient_is_refused(tmp_path):
    env = SEARLEnv(**TINY_SAC)
    env.reset(seed=0)
    data = load_checkpoint(env.save(tmp_path / "good.pt"))
    data["searl"]["population"][1]["agent"]["log_alpha"] = float("nan")
    save_checkpoint(tmp_path / "bad.pt", {k: v for k, v in data.items() if k not in ("format", "version")})
    with pytest.raises(CheckpointError, match="log_alpha nan is not a finite number"):
        SEARLEnv.load(tmp_path / "bad.pt")


@pytest.mark.parametrize(
    "method, settings",
    [("searl", {}), ("single", {"budget": 1500}), ("pbt", {"min_eval_steps": 100}), ("random-search", {"trials": 2})],
)
def test_every_method_runs_sac_and_keeps_an_agent_that_predicts(tmp_path, method, settings):
    base = {k: v for k, v in TINY_SAC.items() if k != "population_size" or method in ("searl", "pbt")}
    cfg = SEARLConfig.from_kwargs(
        **{**base, "method": method, **settings}, out=str(tmp_path / "run"), test_episodes=1, verbosity="quiet"
    )
    result = run_experiment(cfg)
    assert result.interactions >= cfg.run.budget // max(cfg.experiment.trials if method == "random-search" else 1, 1)
    trained = autorl_gym.load_agent(tmp_path / "run")
    assert trained.agent.KIND == "sac"
    action, _ = trained.predict(np.zeros(3, dtype=np.float32))
    assert action.shape == (1,) and -2 <= action[0] <= 2


def test_sac_is_one_folder_and_one_registry_entry():
    from autorl_gym.algorithms.sac import SAC
    from autorl_gym.registry import registered

    assert "sac" in registered() and get_algorithm("sac") is SAC
    assert get_algorithm("sac").name == "sac" and not get_algorithm("sac").auto


@pytest.mark.ray
@pytest.mark.timeout(300)
def test_the_ray_executor_gives_the_serial_sac_run():
    ray = pytest.importorskip("ray")
    try:
        results = []
        for executor in ("serial", "ray"):
            searl = SEARL(SEARLConfig.from_kwargs(**TINY_SAC, executor=executor, num_workers=2, trainer="sequential",
                                                  evaluator="sequential"), seed=3)  # fmt: skip
            searl.start()
            records = searl.generation([4, 3, 2]).records
            results.append(([r["fitness"] for r in records], [float(m.agent.log_alpha) for m in searl.population]))
            searl.close()
        assert results[0] == results[1]
    finally:
        if ray.is_initialized():
            ray.shutdown()


def test_the_sb3_comparison_scores_this_packages_final_elite_as_sb3s_final_model(tmp_path, monkeypatch):
    """benchmarks/reproduction/sac_vs_sb3.py compares like with like: the score of a run of this package is its final
    elite's (the last checkpoint's slot 0, as SB3's final model), and ``best_agent.pt``'s stands beside it."""
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "benchmarks" / "reproduction"))
    import sac_vs_sb3

    from autorl_gym.app.run_directory import RunDirectory
    from autorl_gym.app.runner import load_latest
    from autorl_gym.trained import TrainedAgent

    monkeypatch.setattr(sac_vs_sb3, "EPISODES", 2)
    final, best, saved = sac_vs_sb3.ours_return("Pendulum-v1", 4000, 1, "searl", 2, tmp_path / "run")
    env, _ = load_latest(RunDirectory(tmp_path / "run"))
    elite = TrainedAgent(env.searl.population[0].agent, {"task": "Pendulum-v1"})
    assert final == sac_vs_sb3.mean_return(elite, "Pendulum-v1", 1)
    assert best == sac_vs_sb3.mean_return(autorl_gym.load_agent(tmp_path / "run"), "Pendulum-v1", 1)
    assert final != best and saved < env.searl.interactions  # this run's best validated agent is an earlier one
    env.close()
