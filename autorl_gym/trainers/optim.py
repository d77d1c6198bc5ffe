"""Adam over stacked tensors, a learning rate per member: the optimiser of every algorithm's stacked update."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch


def adam_update(
    params: list[torch.Tensor],
    grads: list[torch.Tensor],
    exp_avg: list[torch.Tensor],
    exp_avg_sq: list[torch.Tensor],
    step_sizes: list[torch.Tensor],
    bias_correction2_sqrt: torch.Tensor,
    beta1: float,
    beta2: float,
    eps: float,
) -> None:
    """In place: ``p -= step_size * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)``, as ``torch.optim.Adam``.

    ``step_sizes[k]`` is ``lr / (1 - beta1^t)`` per member, shaped to broadcast
    over ``params[k]``; the bias correction is a tensor.
    """
    torch._foreach_lerp_(exp_avg, grads, 1 - beta1)
    torch._foreach_mul_(exp_avg_sq, beta2)
    torch._foreach_addcmul_(exp_avg_sq, grads, grads, value=1 - beta2)
    denom = torch._foreach_sqrt(exp_avg_sq)
    torch._foreach_div_(denom, bias_correction2_sqrt)
    torch._foreach_add_(denom, eps)
    update = torch._foreach_div(exp_avg, denom)
    torch._foreach_mul_(update, step_sizes)
    torch._foreach_sub_(params, update)


class BatchedAdam:
    """Adam (as ``torch.optim.Adam``, default betas/eps) over stacked tensors with a learning rate per member."""

    def __init__(
        self,
        params: Sequence[torch.Tensor],
        lr: torch.Tensor,
        betas=(0.9, 0.999),
        eps: float = 1e-8,
        device_step: bool = False,
    ) -> None:
        self.params = list(params)
        self.lr = lr
        self.beta1, self.beta2 = betas
        self.eps = eps
        # device_step: the step count lives on the device (in float64, as Python's float arithmetic), so a step
        # is the same kernels every time and can be captured into a CUDA graph (trainers/graphs.py); the same
        # numbers bit for bit, but ~50 us more per step on a CPU, so only where graphs run.
        self.step_count = torch.zeros((), dtype=torch.float64, device=lr.device) if device_step else 0
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    @torch.no_grad()
    def step(self, grads: Sequence[torch.Tensor]) -> None:
        """One Adam step for every member, in a few foreach calls."""
        self.step_count += 1
        if isinstance(self.step_count, torch.Tensor):
            bias_correction1 = (1 - torch.pow(self.beta1, self.step_count)).float()
            bias_correction2_sqrt = (1 - torch.pow(self.beta2, self.step_count)).sqrt().float()
        else:
            bias_correction1 = 1 - self.beta1**self.step_count
            bias_correction2_sqrt = torch.tensor(math.sqrt(1 - self.beta2**self.step_count), device=self.lr.device)
        step_size = self.lr / bias_correction1
        step_sizes = [step_size.reshape(-1, *([1] * (p.dim() - 1))) for p in self.params]
        adam_update(
            self.params,
            list(grads),
            self.exp_avg,
            self.exp_avg_sq,
            step_sizes,
            bias_correction2_sqrt,
            self.beta1,
            self.beta2,
            self.eps,
        )
