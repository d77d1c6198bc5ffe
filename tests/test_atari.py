"""The pixel path: SEARL-DQN with an evolvable CNN torso on an Atari game (smoke tests: tiny population and budget).

Skipped where ale-py is not installed (CI installs it with the test extras).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("ale_py")
pytest.importorskip("cv2")

from tiny import TINY_ATARI

from autorl_gym import SEARLEnv  # noqa: E402
from autorl_gym.config import SEARLConfig  # noqa: E402


def test_one_atari_generation_with_cnn_mutations_then_an_exact_resume(tmp_path):
    env = SEARLEnv(**TINY_ATARI)
    assert env.pixels and env.config.run.algorithm == "dqn"
    obs, info = env.reset(seed=0)
    assert env.searl.algorithm.reward_clip == 1.0  # reward_clip=None: the Atari convention (CartPole's stays 0)
    assert env.observation_space.contains(obs)
    assert obs["cnn_layers"].tolist() == [2, 2] and obs["cnn_strides"][0, :2].tolist() == [4, 2]
    replay = env.searl.replay
    stacks = replay.observations(np.arange(len(replay)))
    assert stacks.dtype == np.uint8 and stacks.shape[1:] == (4, 84, 84)  # frames stay uint8
    assert stacks.max() > 0 and len(np.unique(replay.actions[: len(replay)])) > 1
    # each frame is stored once: about one new screen per step (and a few per episode start)
    assert replay.frame_count < 1.1 * len(replay) + 8 * 4
    path = env.save(tmp_path / "start.pt")
    obs, _, _, _, info = env.step(np.array([3, 2]))  # architecture (CNN or MLP) and activation
    assert env.observation_space.contains(obs)
    for record in info["records"]:
        assert np.isfinite(record["fitness"]) and "cnn" in record
    for member in env.searl.population:  # every torso keeps the stride product 8
        assert np.prod(member.agent.torso.strides) == 8
    again = SEARLEnv.load(path)
    again.step(np.array([3, 2]))
    for a, b in zip(env.searl.population, again.searl.population):
        for net in ("value", "advantage"):
            for p, q in zip(getattr(a.agent, net).parameters(), getattr(b.agent, net).parameters()):
                assert torch.equal(p, q)
        for p, q in zip(a.agent.torso.parameters(), b.agent.torso.parameters()):
            assert torch.equal(p, q)
    everything = np.arange(len(replay))
    assert len(again.searl.replay) == len(replay)
    for key, value in again.searl.replay.gather(everything).items():
        np.testing.assert_array_equal(value, replay.gather(everything)[key])


def test_bad_pixel_settings_get_one_clear_error():
    with pytest.raises(ValueError, match=r"invalid strides=\[4, 4\]: the product must be 8"):
        SEARLConfig.from_kwargs(cnn_strides=[4, 4], cnn_kernels=[8, 4])
    with pytest.raises(ValueError, match="invalid algorithm='td3' for task 'ALE/Pong-v5'"):
        SEARLEnv(**{**TINY_ATARI, "algorithm": "td3"})  # refused before a game is played
    with pytest.raises(ValueError, match="GiB"):  # 10M pixel transitions (about 75 GiB) do not fit here
        SEARLEnv(**{**TINY_ATARI, "replay_capacity": 10_000_000})
