"""DQN's settings: the ``dqn`` section of a run's configuration."""

from __future__ import annotations

from dataclasses import dataclass

from autorl_gym.choices import MAX_ATOMS, MAX_BATCH, MAX_N_STEP
from autorl_gym.coercion import check


@dataclass
class DQNConfig:
    """Rainbow-style DQN (Hessel et al. 2018) without prioritised replay (the paper's choice: the replay is
    shared), for tasks with a ``Discrete`` action space. Each part can be switched off."""

    n_step: int = 3
    """n-step returns: each stored transition carries the discounted reward of up to n steps of its episode."""
    double_q: bool = True
    """Double Q-learning: the next action is chosen by the online network and valued by the target."""
    dueling: bool = True
    """Separate value and advantage streams (each an evolvable MLP of the member's hidden sizes)."""
    noisy: bool = True
    """Factorised Gaussian noisy linear layers (NoisyNet) in every layer: exploration without epsilon."""
    noisy_std: float = 0.5
    """sigma_0 of the noisy layers' init (sigma = sigma_0 / sqrt(fan_in))."""
    distributional: bool = True
    """C51: a categorical return distribution on a fixed support of evenly spaced atoms in [v_min, v_max] (how
    many: ``atoms``)."""
    atoms: int = 51
    """Atoms of the C51 support."""
    v_min: float | None = None
    """Lowest atom of the C51 support; ``None`` (with ``v_max``): chosen from the task (:func:`c51_support`)."""
    v_max: float | None = None
    """Highest atom of the C51 support; ``None`` (with ``v_min``): chosen from the task. Where rewards are clipped
    (``reward_clip``, Atari) it is Rainbow's and the original code's [-10, 10]; where they are not, the support is
    the discounted return the task's rewards can reach: the per-step rewards seen in the start evaluation (every
    member's, counted as interactions like any other) times ``sum_{k < H} dqn_gamma^k`` for the task's time limit
    ``H``. On CartPole (reward 1, ``H`` 500) that is [0, 99.3]; a fixed [-10, 10] there puts every state more than
    ~11 steps from failure at the top atom for every action."""
    reward_clip: float | None = None
    """Each reward is clipped to ``[-reward_clip, reward_clip]`` before it goes into the replay (the DQN convention on
    Atari, and the original code's ``ClipRewardEnv``: the C51 support of +-10 assumes it). ``None``: 1 on Atari tasks,
    off elsewhere; 0: off. Fitness and every reported return are the game's own, unclipped score."""
    epsilon: float = 0.0
    """Epsilon-greedy probability while collecting experience (on top of the noisy layers; with ``noisy=false``
    it must be > 0, e.g. 0.05)."""
    dqn_gamma: float = 0.99
    """Discount factor of DQN."""
    dqn_batch_size: int = 128
    """Transitions per DQN gradient step (the original code's 128)."""
    dqn_tau: float = 0.005
    """Polyak factor of the soft target update after every DQN step."""
    dqn_grad_clip: float = 10.0
    """Global gradient-norm clip of each DQN step (0: off)."""
    dqn_new_node_choices: tuple[int, ...] = (8, 16, 32)
    """Nodes the architecture operator adds to a DQN member's hidden layer (the paper's appendix I; TD3 members use
    ``new_node_choices``)."""

    @property
    def batch_size(self) -> int:
        """``dqn_batch_size`` (under the name every algorithm's section has)."""
        return self.dqn_batch_size

    def validate(self) -> None:
        """One ``ValueError`` naming the first setting out of its range."""
        check(1 <= self.n_step <= MAX_N_STEP, "n_step", self.n_step, f"1 to {MAX_N_STEP:,}")
        check(self.noisy_std > 0, "noisy_std", self.noisy_std, "> 0")
        check(2 <= self.atoms <= MAX_ATOMS, "atoms", self.atoms, f"2 to {MAX_ATOMS:,}")
        both = f"set together with v_max ({self.v_max}), or both None (chosen from the task)"
        check((self.v_min is None) == (self.v_max is None), "v_min", self.v_min, both)
        check(self.v_min is None or self.v_min < self.v_max, "v_min", self.v_min, f"< v_max ({self.v_max})")
        check(0 <= self.epsilon <= 1, "epsilon", self.epsilon, "a probability in [0, 1]")
        clip = self.reward_clip
        check(clip is None or clip >= 0, "reward_clip", clip, ">= 0 (0: off) or None (auto)")
        explores = "> 0 when noisy=false (nothing else would explore)"
        check(self.noisy or self.epsilon > 0, "epsilon", self.epsilon, explores)
        check(0 <= self.dqn_gamma <= 1, "dqn_gamma", self.dqn_gamma, "in [0, 1]")
        check(1 <= self.dqn_batch_size <= MAX_BATCH, "dqn_batch_size", self.dqn_batch_size, f"1 to {MAX_BATCH:,}")
        check(0 < self.dqn_tau <= 1, "dqn_tau", self.dqn_tau, "in (0, 1]")
        check(self.dqn_grad_clip >= 0, "dqn_grad_clip", self.dqn_grad_clip, ">= 0 (0: no clip)")
        choices = self.dqn_new_node_choices
        ok = len(choices) > 0 and all(n >= 1 for n in choices)
        check(ok, "dqn_new_node_choices", choices, "a non-empty list of >= 1")
