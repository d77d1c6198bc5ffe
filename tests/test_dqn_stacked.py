"""The stacked DQN backend computes what the reference computes, member by member, up to float rounding."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
import torch

from autorl_gym.algorithms import get_algorithm
from autorl_gym.algorithms.dqn import DQNAgent, DQNConfig
from autorl_gym.algorithms.dqn.sequential import train_dqn
from autorl_gym.algorithms.dqn.stacked import StackedDQNTrainer, train_dqn_stacked
from autorl_gym.config import SEARLConfig
from autorl_gym.replay import ReplayMemory
from autorl_gym.searl import SEARL

OBS, ACTIONS = 4, 3
MEMBERS = [([16], "relu"), ([24], "tanh"), ([16], "relu"), ([20], "elu")]  # mixed widths and activations


def filled_replay(seed: int = 0, n: int = 300) -> ReplayMemory:
    rng = np.random.default_rng(seed)
    replay = ReplayMemory(500, (OBS,), (), discrete=True)
    replay.add(
        rng.normal(size=(n, OBS)).astype(np.float32),
        rng.integers(0, ACTIONS, n),
        rng.normal(size=n).astype(np.float32),
        rng.normal(size=(n, OBS)).astype(np.float32),
        (rng.random(n) < 0.1).astype(np.float32),
        np.full(n, 0.97, np.float32),
    )
    return replay


def agents_for(cfg: DQNConfig, members=MEMBERS, layer_norm: bool = True) -> list[DQNAgent]:
    return [
        DQNAgent(
            OBS,
            ACTIONS,
            hidden,
            activation=act,
            lr=1e-3 * (i + 1),
            generator=torch.Generator().manual_seed(i),
            dueling=cfg.dueling,
            noisy=cfg.noisy,
            layer_norm=layer_norm,
            distributional=cfg.distributional,
            atoms=cfg.atoms,
            v_min=-5,
            v_max=5,
        )  # fmt: skip
        for i, (hidden, act) in enumerate(members)
    ]


def assert_same_weights(a: DQNAgent, b: DQNAgent, atol: float = 3e-5) -> None:
    """Equal up to float rounding: Adam turns rounding-level gradient differences into up to ~lr x 1e-3."""
    wa, wb = a.state()["weights"], b.state()["weights"]
    assert wa.keys() == wb.keys()
    for net in wa:
        assert wa[net].keys() == wb[net].keys()  # sigmas included
        for key in wa[net]:
            torch.testing.assert_close(wa[net][key], wb[net][key], atol=atol, rtol=0, msg=f"{net}.{key}")


FLAGS = list(itertools.product([True, False], repeat=4))


@pytest.mark.parametrize(("dueling", "noisy", "distributional", "double_q"), FLAGS)
def test_stacked_phase_equals_the_reference_for_every_rainbow_switch(dueling, noisy, distributional, double_q):
    cfg = DQNConfig(
        dqn_batch_size=16, dueling=dueling, noisy=noisy, distributional=distributional, double_q=double_q, atoms=11
    )
    replay = filled_replay()
    stacked = agents_for(cfg)
    reference = [copy.deepcopy(a) for a in stacked]
    seeds = [11, 12, 13, 14]
    want = [train_dqn(a, replay, 25, cfg, s) for a, s in zip(reference, seeds)]
    got = train_dqn_stacked(stacked, replay, 25, cfg, seeds)
    for a, b, g, w in zip(stacked, reference, got, want):
        assert_same_weights(a, b)
        assert g.value_loss == pytest.approx(w.value_loss, abs=1e-5) and g.steps == w.steps == 25
        assert not g.diverged
        assert not any(getattr(layer, "noise_on", False) for net in a.networks.values() for layer in net.linears)


def assert_stacked_phase_matches(cfg: DQNConfig, replay: ReplayMemory, steps: int, layer_norm: bool = True) -> None:
    """Members 0-3 (seeds 0-3) trained stacked and one by one with the reference end with the same weights."""
    stacked = agents_for(cfg, layer_norm=layer_norm)
    reference = [copy.deepcopy(a) for a in stacked]
    for a, s in zip(reference, range(4)):
        train_dqn(a, replay, steps, cfg, s)
    train_dqn_stacked(stacked, replay, steps, cfg, list(range(4)))
    for a, b in zip(stacked, reference):
        assert_same_weights(a, b)


def test_stacked_phase_without_layer_norm_equals_the_reference():
    assert_stacked_phase_matches(DQNConfig(dqn_batch_size=16, atoms=11), filled_replay(2), 15, layer_norm=False)


def test_the_gradient_clip_binds_per_member():
    """A tiny clip binds for every member (each one's own global norm), and the stack still equals the reference."""
    assert_stacked_phase_matches(DQNConfig(dqn_batch_size=16, atoms=11, dqn_grad_clip=0.01), filled_replay(1), 10)


def test_the_trainer_groups_by_depth_and_uses_per_member_replays():
    cfg = DQNConfig(dqn_batch_size=8, atoms=11)
    members = [([16], "relu"), ([16, 8], "relu"), ([12], "tanh"), ([8, 8], "elu"), ([10, 6, 4], "relu")]
    replays = [filled_replay(seed) for seed in range(len(members))]
    stacked = agents_for(cfg, members)
    reference = [copy.deepcopy(a) for a in stacked]
    seeds = [5, 6, 7, 8, 9]
    want = [train_dqn(a, r, 12, cfg, s) for a, r, s in zip(reference, replays, seeds)]
    got = StackedDQNTrainer(cfg).train(stacked, replays, 12, seeds)
    for a, b, g, w in zip(stacked, reference, got, want):
        assert_same_weights(a, b)
        assert g.value_loss == pytest.approx(w.value_loss, abs=1e-5)


def test_the_backend_is_chosen_for_dqn_and_fused_is_refused():
    resolve = get_algorithm("dqn").resolve_trainer
    assert resolve("stacked", "cpu", 4, False, keep_learner=False) == "stacked"
    assert resolve("auto", "cpu", 4, False, keep_learner=False) == "sequential"  # measured: small stacks lose
    assert resolve("auto", "cpu", 20, False, keep_learner=False) == "stacked"
    assert resolve("auto", "cpu", 20, True, keep_learner=False) == "sequential"
    assert resolve("auto", "cpu", 20, False, keep_learner=True) == "sequential"
    cfg = SEARLConfig.from_kwargs(task="CartPole-v1", population_size=20)
    searl = SEARL(cfg, seed=0)
    assert searl.cfg.run.trainer == "stacked" and searl.trainer.name == "stacked"
    searl.close()
    with pytest.raises(ValueError, match="invalid trainer='fused' for algorithm='dqn'"):
        resolve("fused", "cpu", 4, False, keep_learner=False)


def test_a_searl_dqn_generation_with_the_stacked_backend_matches_the_reference():
    from autorl_gym import SEARLEnv

    tiny = dict(task="CartPole-v1", population_size=3, hidden_sizes=[16], min_eval_steps=50, budget=1500,
                train_fraction=0.1, min_train_steps=20, dqn_batch_size=32, atoms=11, torch_threads=1)  # fmt: skip
    runs = {}
    for trainer in ("sequential", "stacked"):
        env = SEARLEnv(**tiny, trainer=trainer)
        env.reset(seed=3)
        env.step(np.array([0, 0, 0]))  # noop: every member trains, none changes shape
        runs[trainer] = env
    assert runs["stacked"].trainer_backend == "stacked"
    for a, b in zip(runs["stacked"].searl.population, runs["sequential"].searl.population):
        assert_same_weights(a.agent, b.agent)
