"""The core loop itself, without the meta-environment: ``SEARL.start()`` then ``SEARL.generation(codes)``."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tiny import TINY_META_EPISODE

from autorl_gym.config import OPERATORS, SEARLConfig
from autorl_gym.searl import SEARL, fitness_summary, replay_count

NOOP, HYPERPARAMETER = OPERATORS.index("noop"), OPERATORS.index("hyperparameter")


def tiny_searl(seed: int = 0, **overrides) -> SEARL:
    return SEARL(SEARLConfig.from_kwargs(**{**TINY_META_EPISODE, "population_size": 3, **overrides}), seed=seed)


def weights(searl: SEARL) -> list[torch.Tensor]:
    return [p.detach().clone() for m in searl.population for net in m.agent.networks.values() for p in net.parameters()]


def run(searl: SEARL, generations: int, code: int = NOOP) -> list:
    results = [searl.start()]
    for _ in range(generations):
        results.append(searl.generation([code] * len(searl.population)))
    return results


def test_start_evaluates_every_member_and_fills_the_shared_replay():
    searl = tiny_searl()
    result = searl.start()
    assert searl.started and len(result.records) == 3 and all(r["operator"] == "init" for r in result.records)
    assert result.frames == searl.interactions == len(searl.replay) >= 3 * TINY_META_EPISODE["min_eval_steps"]
    assert all(r is searl.replays[0] for r in searl.replays) and replay_count(searl.cfg) == 1
    with pytest.raises(RuntimeError, match="already called"):
        searl.start()
    searl.close()


def test_generation_needs_a_start_and_one_valid_code_per_slot():
    searl = tiny_searl()
    with pytest.raises(RuntimeError, match="call SEARL.start"):
        searl.generation([NOOP] * 3)
    searl.start()
    with pytest.raises(ValueError, match="3 integers, one per slot"):
        searl.generation([NOOP] * 2)
    with pytest.raises(ValueError, match=f"each must be in 0..{len(OPERATORS) - 1}"):
        searl.generation([NOOP, NOOP, len(OPERATORS)])
    searl.close()


def test_a_generation_trains_evaluates_counts_and_selects_with_the_elite_kept():
    searl = tiny_searl()
    searl.start()
    before = searl.interactions
    steps = searl.train_steps(searl.last_frames)  # from the frames of the evaluation before
    run = searl.cfg.run
    assert steps == max(run.min_train_steps, int(run.train_fraction * searl.last_frames))
    result = searl.generation([NOOP] * 3)
    assert all(r["train_steps"] == steps for r in result.records)
    assert all(m.age == 1 for m in searl.population)  # every lineage trained once
    assert searl.interactions == before + result.frames and searl.last_frames == result.frames
    assert all(np.isfinite(r["value_loss"]) for r in result.records)
    elite = int(np.argmax([r["fitness"] for r in result.records]))
    assert result.selected[0] == elite  # elitism: the best evaluated member is slot 0 of the new population
    assert searl.population[0].parent_id == result.records[elite]["id"]
    assert searl.generation_count == 1
    searl.close()


def test_an_elite_kept_from_mutation_is_untouched_and_a_mutation_changes_exactly_one_rate():
    searl = tiny_searl(mutate_elite=False)
    searl.start()
    rates = [(m.agent.actor_lr, m.agent.critic_lr) for m in searl.population]
    records = searl.mutate([HYPERPARAMETER] * 3)
    assert records[0]["operator"] == "noop" and "elite is not mutated" in records[0]["argument"]["reason"]
    assert (searl.population[0].agent.actor_lr, searl.population[0].agent.critic_lr) == rates[0]
    for slot in (1, 2):
        after = (searl.population[slot].agent.actor_lr, searl.population[slot].agent.critic_lr)
        assert sum(a != b for a, b in zip(after, rates[slot])) == 1  # one of the two rates changed
    searl.close()


def test_same_seed_same_codes_same_run_and_another_seed_differs():
    a, b, c = tiny_searl(seed=7), tiny_searl(seed=7), tiny_searl(seed=8)
    ra, rb, rc = run(a, 2), run(b, 2), run(c, 2)
    assert [r.selected for r in ra] == [r.selected for r in rb]
    assert [[x["fitness"] for x in r.records] for r in ra] == [[x["fitness"] for x in r.records] for r in rb]
    assert all(torch.equal(p, q) for p, q in zip(weights(a), weights(b)))
    assert [x["fitness"] for x in ra[-1].records] != [x["fitness"] for x in rc[-1].records]
    for s in (a, b, c):
        s.close()


def test_state_restores_a_run_that_goes_on_exactly():
    a = tiny_searl(seed=3)
    run(a, 1)
    state = a.state()
    b = tiny_searl(seed=99)  # another seed: everything that matters comes from the state
    b.load_state(state)
    codes = [HYPERPARAMETER, NOOP, HYPERPARAMETER]
    ra, rb = a.generation(codes), b.generation(codes)
    assert [r["fitness"] for r in ra.records] == [r["fitness"] for r in rb.records]
    assert ra.selected == rb.selected and a.interactions == b.interactions
    assert all(torch.equal(p, q) for p, q in zip(weights(a), weights(b)))
    a.close()
    b.close()


def test_without_a_shared_replay_each_slot_keeps_its_lineage_replay():
    searl = tiny_searl(shared_replay=False)
    searl.start()
    assert replay_count(searl.cfg) == 3 and len({id(r) for r in searl.replays}) == 3
    result = searl.generation([NOOP] * 3)
    assert len({id(r) for r in searl.replays}) == 3  # a parent chosen twice: its child gets a copy
    assert sum(len(r) for r in searl.replays) >= result.frames
    searl.close()


def test_fitness_summary_ranks_minus_inf_and_skips_it_in_the_averages():
    best, mean, median = fitness_summary([{"fitness": -np.inf}, {"fitness": 1.0}, {"fitness": 3.0}])
    assert (best, mean, median) == (3.0, 2.0, 2.0)
    best, mean, median = fitness_summary([{"fitness": -np.inf}])
    assert best == -np.inf and np.isnan(mean) and np.isnan(median)
