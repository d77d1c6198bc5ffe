"""How much does adding nodes change a trained network, keeping the LayerNorm's gain and shift or resetting them?

The original code rebuilds a widened layer's LayerNorm (gain 1, shift 0 for every unit); ours keeps the trained
gain and shift of the old units (new units: 1 and 0). From a checkpoint of a run that learned, each network of the
elite gets ``--nodes`` more units in each hidden layer in turn, both ways, and the script prints the change of its
output on the replay's states, relative to the output's own spread (std over states), median over draws.

    python benchmarks/grow_layernorm.py --checkpoint runs/p4/checkpoints/gen_000026.pt
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
import torch

from autorl_gym.env import SEARLEnv


@torch.no_grad()
def relative_change(before, after, x: torch.Tensor) -> float:
    y0, y1 = before(x), after(x)
    return float((y1 - y0).abs().mean() / y0.std(0).mean().clamp_min(1e-8))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--nodes", type=int, nargs="+", default=[16, 32, 64])
    parser.add_argument("--draws", type=int, default=5)
    args = parser.parse_args()
    searl = SEARLEnv.load(args.checkpoint).searl
    agent = searl.population[0].agent
    replay = searl.replay
    idx = np.linspace(0, len(replay) - 1, min(len(replay), 2000)).astype(np.int64)
    obs = torch.as_tensor(replay.obs[idx])
    inputs = {"actor": obs, "critic_1": torch.cat([obs, torch.as_tensor(replay.actions[idx])], -1)}
    print(f"{args.checkpoint}: elite {agent.hidden_sizes}, activation {agent.actor.activation}")
    print(f"{'network':>9} {'layer':>5} {'nodes':>5} {'kept gain/shift':>16} {'reset (original)':>17}")
    for name, x in inputs.items():
        net = agent.networks[name]
        for layer in range(len(net.hidden)):
            for nodes in args.nodes:
                if nodes > net.room(layer):
                    continue
                kept, reset = [], []
                for draw in range(args.draws):
                    grown = copy.deepcopy(net)
                    grown.add_nodes(layer, nodes, generator=torch.Generator().manual_seed(draw))
                    kept.append(relative_change(net, grown, x))
                    with torch.no_grad():
                        grown.norms[layer].weight.fill_(1.0)
                        grown.norms[layer].bias.zero_()
                    reset.append(relative_change(net, grown, x))
                print(f"{name:>9} {layer:>5} {nodes:>5} {np.median(kept):>16.3f} {np.median(reset):>17.3f}")


if __name__ == "__main__":
    main()
