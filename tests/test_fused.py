"""The fused CPU backend (hand-written gradients + C kernels) computes what the modules and the reference compute."""

from __future__ import annotations

import copy
import shutil

import numpy as np
import pytest
import torch
from tiny import agents_from_specs, make_replay, max_weight_diff

import autorl_gym.algorithms.td3.backends as trainers
from autorl_gym.algorithms.td3 import TD3Agent, TD3Config, fused, kernels, make_trainer
from autorl_gym.algorithms.td3.fused import FlatAdam, FlatStack, FusedTrainer, train_td3_fused
from autorl_gym.algorithms.td3.kernels import load_kernels
from autorl_gym.algorithms.td3.sequential import SequentialTrainer, train_td3
from autorl_gym.algorithms.td3.stacked import StackedTrainer, train_td3_stacked
from autorl_gym.networks import ACTIVATION_IDS, EvolvableMLP
from autorl_gym.stacking import LN_EPS
from autorl_gym.trainers import phase

pytestmark = pytest.mark.skipif(kernels.find_cxx_compiler() is None, reason="the fused kernels need a C++ compiler")

IN_DIM = 5
# Four members per stack: mixed widths (so padding) and every activation; depth d takes the first d widths.
WIDTHS = [[6, 9, 5], [11, 4, 7], [3, 7, 2], [8, 8, 8]]
ACTS = ["relu", "elu", "tanh", "elu"]
HEADS = {"actor": ("tanh", 2), "critic": (None, 1)}  # output activation, out_dim


# ------------------------------------------------------------------ helpers
def make_nets(depth: int, layer_norm: bool, head: str, seed: int = 0) -> list[EvolvableMLP]:
    """The four members of WIDTHS/ACTS at ``depth``; LayerNorm gains/shifts randomised (not the 1/0 init)."""
    g = torch.Generator().manual_seed(seed)
    output_activation, out_dim = HEADS[head]
    nets = []
    for widths, act in zip(WIDTHS, ACTS):
        net = EvolvableMLP(
            IN_DIM,
            out_dim,
            widths[:depth],
            activation=act,
            layer_norm=layer_norm,
            output_activation=output_activation,
            generator=g,
        )
        if layer_norm:
            with torch.no_grad():
                for norm in net.norms:
                    norm.weight.copy_(torch.randn(norm.weight.shape, generator=g) * 2.0)
                    norm.bias.copy_(torch.randn(norm.bias.shape, generator=g))
        nets.append(net)
    return nets


def big_inputs(m: int, batch: int, g: torch.Generator) -> torch.Tensor:
    """Inputs with some large entries, so elu's negative and tanh's saturated ranges are reached."""
    x = torch.randn(m, batch, IN_DIM, generator=g) * 3.0
    big = torch.rand(m, batch, IN_DIM, generator=g) < 0.25
    return torch.where(big, x * 10.0, x)


def member_tensors(net: EvolvableMLP) -> list[torch.Tensor]:
    """A member's parameters in the stack's documented layout: per hidden layer W, b (, gain, shift), then out W, b."""
    out = []
    for linear, norm in zip(net.hidden, net.norms):
        out += [linear.weight, linear.bias]
        if net.layer_norm:
            out += [norm.weight, norm.bias]
    return out + [net.out.weight, net.out.bias]


def unpadded(stack: FlatStack, views: list[torch.Tensor], k: int, i: int, like: torch.Tensor) -> torch.Tensor:
    """Member ``i``'s real block of padded stack tensor ``k``, shaped like its own tensor ``like``."""
    return stack.block(views, k, i, like)


def real_mask(stack: FlatStack, nets: list[EvolvableMLP]) -> torch.Tensor:
    """Flat bool buffer: True at the elements that belong to a member (False at padding), from the shapes alone."""
    mask = torch.zeros(stack.numel)
    views = stack.views(mask)
    for i, net in enumerate(nets):
        for k, t in enumerate(member_tensors(net)):
            unpadded(stack, views, k, i, t).fill_(1.0)
    return mask.bool()


# Same depth within a group; critic_1's activation differs from the actor's and critic_2's.
AGENT_SPECS = {
    1: [([32], "relu", "tanh", 1e-3, 2e-3), ([48], "tanh", "relu", 5e-4, 1e-3), ([24], "elu", "elu", 3e-3, 1e-4)],
    2: [
        ([32, 16], "elu", "relu", 1e-3, 1e-3),
        ([16, 40], "relu", "tanh", 2e-4, 4e-3),
        ([8, 12], "tanh", "elu", 2e-3, 5e-4),
    ],
}


def make_agents(depths, layer_norm: bool) -> list[TD3Agent]:
    return agents_from_specs([spec for depth in depths for spec in AGENT_SPECS[depth]], layer_norm)


CASES = [(d, ln, head) for d in (1, 2, 3) for ln in (True, False) for head in ("actor", "critic")]


# ------------------------------------------------------------------ forward / backward
@pytest.mark.parametrize("depth, layer_norm, head", CASES)
def test_forward_matches_each_module(depth, layer_norm, head):
    """The padded stack computes every member's own forward, also when only the first members are passed."""
    nets = make_nets(depth, layer_norm, head)
    stack = FlatStack(nets)
    x = big_inputs(len(nets), 9, torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = [net(x[i]) for i, net in enumerate(nets)]
    out = stack.forward(stack.params, x)
    saved, _ = stack.forward(stack.params, x, save=True)
    for i in range(len(nets)):
        torch.testing.assert_close(out[i], expected[i], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(saved, out, atol=0, rtol=0)
    # The first k members alone (how critic 1 of the twin stack is used).
    k = 2
    part = stack.forward([p[:k] for p in stack.params], x[:k].contiguous())
    assert part.shape == (k, 9, nets[0].out_dim)
    for i in range(k):
        torch.testing.assert_close(part[i], expected[i], atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("depth, layer_norm, head", CASES)
def test_backward_matches_autograd(depth, layer_norm, head):
    """Every parameter and input gradient equals autograd on the member's module; padded gradients are exactly 0."""
    nets = make_nets(depth, layer_norm, head)
    stack = FlatStack(nets)
    g = torch.Generator().manual_seed(2)
    x = big_inputs(len(nets), 7, g)
    d_out = torch.randn(len(nets), 7, nets[0].out_dim, generator=g)

    grad_flat = torch.full((stack.numel,), float("nan"))  # backward must overwrite, not accumulate
    grads = stack.views(grad_flat)
    _, cache = stack.forward(stack.params, x, save=True)
    d_x = stack.backward(stack.params, cache, d_out, grads, input_grad=True)

    for i, net in enumerate(nets):
        xi = x[i].clone().requires_grad_(True)
        net.zero_grad()
        (net(xi) * d_out[i]).sum().backward()
        for k, t in enumerate(member_tensors(net)):
            torch.testing.assert_close(unpadded(stack, grads, k, i, t), t.grad, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(d_x[i], xi.grad, atol=1e-5, rtol=1e-4)
    assert torch.all(grad_flat[~real_mask(stack, nets)] == 0)

    # First k members, input gradient only (the actor's gradient through critic 1).
    k = 2
    part = [p[:k] for p in stack.params]
    _, cache = stack.forward(part, x[:k].contiguous(), save=True)
    d_x_part = stack.backward(part, cache, d_out[:k].contiguous(), None, input_grad=True)
    torch.testing.assert_close(d_x_part, d_x[:k], atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("layer_norm", [True, False])
def test_padded_units_stay_zero_through_training(layer_norm):
    """FlatAdam steps on backward's gradients change the real weights and leave every padded element exactly 0."""
    nets = make_nets(2, layer_norm, "critic")
    stack = FlatStack(nets)
    mask = real_mask(stack, nets)
    assert (~mask).any()  # there is padding, including layer 1's padded input columns
    before = FlatStack(nets).params
    opt = FlatAdam(stack, stack.flat, torch.full((len(nets),), 1e-2))
    grads = stack.views(opt.grad)
    g = torch.Generator().manual_seed(3)
    x = big_inputs(len(nets), 16, g)
    target = torch.randn(len(nets), 16, 1, generator=g)
    for _ in range(5):
        out, cache = stack.forward(stack.params, x, save=True)
        stack.backward(stack.params, cache, 2.0 * (out - target), grads)
        opt.step()
    assert torch.all(stack.flat[~mask] == 0)
    assert torch.all(opt.grad[~mask] == 0)
    for i, net in enumerate(nets):  # every real tensor of every member trained
        for k, t in enumerate(member_tensors(net)):
            assert not torch.equal(unpadded(stack, before, k, i, t), unpadded(stack, stack.params, k, i, t))
    # Explicitly: member 2 (widths [3, 7]) padded units of layer 0 and padded input rows of layer 1
    # (hidden weights are stored transposed, (in, out)).
    w0, w1 = stack.params[0], stack.params[4 if layer_norm else 2]
    assert torch.all(w0[2, :, 3:] == 0) and torch.all(w1[2, 3:, :] == 0) and torch.all(w1[2, :, 7:] == 0)


def test_flat_adam_matches_torch_adam_per_member():
    """Ten FlatAdam steps with a learning rate per member equal torch.optim.Adam run on each member alone.

    Tolerance: float rounding; a member getting another's rate or a wrong bias correction is off
    by about lr per step.
    """
    nets = make_nets(2, True, "actor")
    lrs = [1e-2, 1e-3, 1e-4, 3e-3]
    refs = [copy.deepcopy(net) for net in nets]
    stack = FlatStack(nets)
    opt = FlatAdam(stack, stack.flat, torch.tensor(lrs))
    grads = stack.views(opt.grad)
    torch_opts = [torch.optim.Adam(member_tensors(ref), lr=lr) for ref, lr in zip(refs, lrs)]
    g = torch.Generator().manual_seed(4)
    for _ in range(10):
        for i, (ref, o) in enumerate(zip(refs, torch_opts)):
            for k, t in enumerate(member_tensors(ref)):
                t.grad = torch.randn(t.shape, generator=g)
                unpadded(stack, grads, k, i, t).copy_(t.grad)
            o.step()
        opt.step()
    for i, ref in enumerate(refs):
        for k, t in enumerate(member_tensors(ref)):
            torch.testing.assert_close(unpadded(stack, stack.params, k, i, t), t.detach(), atol=1e-7, rtol=1e-6)
    assert torch.all(stack.flat[~real_mask(stack, nets)] == 0)


def test_flat_adam_first_step_is_exactly_lr():
    """Adam's first step is lr * g / (|g| + eps) (bias-corrected): -lr to float rounding, as torch.optim.Adam gives.

    (1 - beta2 formed in float would be 1 - 0.999f = 0.00099998713: a step 6.7e-6 too large.)
    """
    stack = FlatStack([EvolvableMLP(1, 1, [1], layer_norm=False)])
    stack.flat.zero_()
    opt = FlatAdam(stack, stack.flat, torch.tensor([1.0]))
    opt.grad.fill_(1.0)
    opt.step()
    p = torch.zeros(stack.numel, requires_grad=True)
    p.grad = torch.ones(stack.numel)
    torch.optim.Adam([p], lr=1.0).step()
    torch.testing.assert_close(stack.flat, p.detach(), atol=0, rtol=1e-6)


def test_write_back_copies_exactly_the_unpadded_slices():
    """write_back puts each member's real block into its own (same) tensors; rebuilding gives the stack back."""
    nets = make_nets(3, True, "critic")
    stack = FlatStack(nets)
    mask = real_mask(stack, nets)
    tensors_before = [member_tensors(net) for net in nets]
    with torch.no_grad():
        stack.flat.copy_(torch.randn(stack.numel, generator=torch.Generator().manual_seed(5)))  # padding too
    stack.write_back(nets)
    for i, net in enumerate(nets):
        for k, (t, old) in enumerate(zip(member_tensors(net), tensors_before[i])):
            assert t is old  # in place: optimisers and references elsewhere stay valid
            assert torch.equal(t, unpadded(stack, stack.params, k, i, t))
    rebuilt = FlatStack(nets)
    assert torch.equal(rebuilt.flat, torch.where(mask, stack.flat, torch.zeros(())))
    assert [n.hidden_sizes for n in nets] == [w[:3] for w in WIDTHS]


# ------------------------------------------------------------------ the training phase
@pytest.mark.parametrize("phase_fn", [train_td3_fused, train_td3_stacked], ids=["fused", "stacked"])
@pytest.mark.parametrize(
    "depth, layer_norm, block, grad_clip",
    [(1, True, 100, None), (1, False, 5, None), (2, True, 5, None), (2, False, 100, None), (2, True, 5, 0.05)],
)
def test_stacked_phases_match_sequential(depth, layer_norm, block, grad_clip, phase_fn, monkeypatch):
    """One phase of the fused (and of the stacked) update equals train_td3 per member (weights within 1e-5,
    losses approx), also with an active gradient clamp (grad_clip=0.05)."""
    monkeypatch.setattr(phase, "DRAW_BLOCK", block)  # 5: draws of 5, 5, 2 updates (policy delay across draws)
    replay = make_replay()
    agents = make_agents([depth], layer_norm)
    seq = [a.clone() for a in agents]
    fus = [a.clone() for a in agents]
    seeds = [101, 102, 103]
    cfg = TD3Config(batch_size=32) if grad_clip is None else TD3Config(batch_size=32, grad_clip=grad_clip)
    seq_stats = [train_td3(a, replay, 12, cfg, s) for a, s in zip(seq, seeds)]
    fus_stats = phase_fn(fus, replay, 12, cfg, seeds)
    for s, f, original in zip(seq, fus, agents):
        assert max_weight_diff(s, original) > 1e-4  # training really changed the weights
        assert max_weight_diff(s, f) < 1e-5
        assert f.hidden_sizes == original.hidden_sizes
    for s, f in zip(seq_stats, fus_stats):
        assert f.steps == 12 and not f.diverged
        assert f.value_loss == pytest.approx(s.value_loss, rel=1e-4)
        assert f.actor_loss == pytest.approx(s.actor_loss, rel=1e-4, abs=1e-6)
    if grad_clip is not None:  # the clamp really acted in the reference
        unclipped = [a.clone() for a in agents]
        for a, s in zip(unclipped, seeds):
            train_td3(a, replay, 12, TD3Config(batch_size=32, grad_clip=0.0), s)
        assert all(max_weight_diff(s, u) > 1e-4 for s, u in zip(seq, unclipped))


def test_fused_trainer_runs_each_depth_fused(monkeypatch):
    """FusedTrainer sends each same-depth group, and a member alone at its depth, through train_td3_fused (never
    the reference) and matches sequential."""
    calls = []
    real = fused.train_td3_fused
    monkeypatch.setattr(fused, "train_td3_fused", lambda agents, *a: calls.append(len(agents)) or real(agents, *a))
    monkeypatch.setattr(FusedTrainer, "reference", staticmethod(lambda *a: pytest.fail("reference update used")))
    replay = make_replay()
    agents = make_agents([1, 2], True) + agents_from_specs([([16, 8, 24], "tanh", "relu", 1e-3, 2e-3)], True)
    seq = [a.clone() for a in agents]
    fus = [a.clone() for a in agents]
    seeds = [1, 2, 3, 4, 5, 6, 7]
    cfg = TD3Config(batch_size=16)
    SequentialTrainer(cfg).train(seq, replay, 6, seeds)
    trainer = FusedTrainer(cfg)
    assert trainer.name == "fused" and trainer.chunk_floats is None and trainer.max_width is None
    trainer.train(fus, replay, 6, seeds)
    assert sorted(calls) == [1, 3, 3]
    for s, f in zip(seq, fus):
        assert max_weight_diff(s, f) < 1e-5


# ------------------------------------------------------------------ building the kernels
def test_kernel_build_leaves_one_library_and_no_temp_files(tmp_path, monkeypatch):
    """A fresh cache folder gets exactly one kernels-*.so (no temp files); a second load reuses it."""
    assert load_kernels() is load_kernels()  # cached per process
    cache = tmp_path / "cache"
    monkeypatch.setenv("AUTORL_GYM_CACHE", str(cache))
    lib = load_kernels.__wrapped__()
    files = list(cache.iterdir())
    assert len(files) == 1 and files[0].name.startswith("kernels-") and files[0].suffix == ".so"
    assert all(hasattr(lib, name) for name in ("ln_act_forward", "ln_act_backward", "adam_step"))
    stamp = files[0].stat().st_mtime_ns
    load_kernels.__wrapped__()
    assert list(cache.iterdir()) == files and files[0].stat().st_mtime_ns == stamp  # not rebuilt


def test_kernel_build_without_a_compiler_names_it(tmp_path, monkeypatch):
    """No $CXX and nothing on PATH: a RuntimeError that says a C++ compiler is missing."""
    monkeypatch.setenv("AUTORL_GYM_CACHE", str(tmp_path))
    monkeypatch.delenv("CXX", raising=False)
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match=r"C\+\+ compiler"):
        load_kernels.__wrapped__()


def test_failed_kernel_build_raises_and_leaves_no_files(tmp_path, monkeypatch):
    """A compiler that fails (``false``) gives a RuntimeError and no partial or temporary file in the cache."""
    if shutil.which("false") is None:
        pytest.skip("no `false` program")
    monkeypatch.setenv("AUTORL_GYM_CACHE", str(tmp_path))
    monkeypatch.setenv("CXX", "false")
    with pytest.raises(RuntimeError, match="failed"):
        load_kernels.__wrapped__()
    assert list(tmp_path.iterdir()) == []


def test_unusable_cache_folder_gives_one_clear_error(tmp_path, monkeypatch):
    """A cache path that cannot be a folder (a file is there): RuntimeError naming AUTORL_GYM_CACHE, not an OSError."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    monkeypatch.setenv("AUTORL_GYM_CACHE", str(blocker / "cache"))
    with pytest.raises(RuntimeError, match="AUTORL_GYM_CACHE"):
        load_kernels.__wrapped__()


@pytest.mark.parametrize("activation, low, high", [("elu", -80.0, 5.0), ("tanh", -12.0, 12.0)])
def test_kernel_activations_match_float64(activation, low, high):
    """The kernel's elu and tanh (own exp polynomial) stay within 2e-7 of float64 over their whole range."""
    u = torch.linspace(low, high, 40_001).reshape(1, 1, -1).contiguous()
    width = u.shape[-1]
    zeros = torch.zeros(1, width)
    counts = torch.tensor([width], dtype=torch.int32)
    acts = torch.tensor([ACTIVATION_IDS[activation]], dtype=torch.int32)
    y = torch.empty_like(u)
    kernels.ln_act_forward(u, zeros, zeros, zeros, counts, acts, False, LN_EPS, y)
    reference = torch.nn.functional.elu(u.double()) if activation == "elu" else torch.tanh(u.double())
    assert (y.double() - reference).abs().max().item() < 2e-7


# ------------------------------------------------------------------ choosing the backend
def test_default_backend_is_fused_and_falls_back_without_kernels(monkeypatch):
    """trainer="auto" picks the kernels when they build, else the stacked autograd update (with its chunk cap)."""
    cfg = TD3Config()
    assert trainers.resolve_trainer("auto", "cpu") == "fused"
    assert isinstance(make_trainer("auto", cfg), FusedTrainer)
    monkeypatch.setattr(trainers, "fused_available", lambda: False)
    assert trainers.resolve_trainer("auto", "cpu") == "stacked"
    trainer = make_trainer("auto", cfg)
    assert isinstance(trainer, StackedTrainer)
    assert trainer.chunk_floats == StackedTrainer.AUTO_CHUNK_FLOATS


# ------------------------------------------------------------------ the checked boundary
M, B, W = 2, 4, 6


def forward_args() -> dict[str, torch.Tensor]:
    """Valid arguments of kernels.ln_act_forward without LayerNorm statistics: M=2 members, B=4 rows, width 6."""
    g = torch.Generator().manual_seed(7)
    return dict(
        h=torch.randn(M, B, W, generator=g),
        bias=torch.zeros(M, W),
        gain=torch.ones(M, W),
        shift=torch.zeros(M, W),
        counts=torch.tensor([3, W], dtype=torch.int32),
        acts=torch.tensor([ACTIVATION_IDS["relu"], ACTIVATION_IDS["tanh"]], dtype=torch.int32),
        y=torch.empty(M, B, W),
    )


def call_forward(args: dict[str, torch.Tensor]) -> None:
    kernels.ln_act_forward(
        args["h"], args["bias"], args["gain"], args["shift"], args["counts"], args["acts"], True, LN_EPS, args["y"]
    )


BAD_ARGUMENTS = {
    "float64": ("h", lambda t: t.double()),
    "non-contiguous": ("gain", lambda t: t.t().contiguous().t()),
    "wrong shape": ("bias", lambda t: torch.zeros(M, W + 1)),
    "int64 counts": ("counts", lambda t: t.long()),
    "wrong-shape output": ("y", lambda t: torch.empty(M, B, W - 1)),
}


@pytest.mark.parametrize("case", list(BAD_ARGUMENTS))
def test_checked_boundary_refuses_a_bad_tensor_naming_it(case):
    """A wrong dtype, a non-contiguous tensor or a wrong shape: one ValueError naming the argument, before any C."""
    name, spoil = BAD_ARGUMENTS[case]
    call_forward(forward_args())  # the valid call runs
    args = forward_args()
    args[name] = spoil(args[name])
    if case == "non-contiguous":
        assert not args[name].is_contiguous()
    with pytest.raises(ValueError, match=f"kernel argument {name}\\b"):
        call_forward(args)


def test_checked_boundary_refuses_bad_adam_buffers():
    n = 10
    good = [torch.zeros(n) for _ in range(5)]
    kernels.adam_step(*good, 0.9, 0.999, 0.1, 0.03, 1e-8, 0.0)
    for k, name in enumerate(["params", "grad", "exp_avg", "exp_avg_sq", "lr"]):
        bad = list(good)
        bad[k] = torch.zeros(n, dtype=torch.float64) if k < 4 else torch.zeros(n + 1)
        with pytest.raises(ValueError, match=f"kernel argument {name}\\b"):
            kernels.adam_step(*bad, 0.9, 0.999, 0.1, 0.03, 1e-8, 0.0)


def test_kernels_refuse_an_activation_id_outside_the_table_and_a_bad_unit_count():
    """The C kernels check every member's activation id and unit count (error code -> ValueError)."""
    args = forward_args()
    args["acts"] = torch.tensor([0, 7], dtype=torch.int32)
    with pytest.raises(ValueError, match="refused its input: an activation id"):
        call_forward(args)
    dh = torch.empty(M, B, W)
    with pytest.raises(ValueError, match="refused its input: an activation id"):
        kernels.ln_act_backward(
            torch.ones(M, B, W), None, args["h"], args["bias"], None, None, args["gain"], args["shift"],
            args["counts"], args["acts"], False, dh,
        )  # fmt: skip
    args = forward_args()
    args["counts"] = torch.tensor([3, W + 1], dtype=torch.int32)
    with pytest.raises(ValueError, match="unit count"):
        call_forward(args)


def test_a_bound_kernel_call_checks_once_and_computes_what_the_direct_call_does():
    """``bind=True`` checks the arguments at once (a bad one: the same ValueError, at binding) and returns a call
    that, run after its inputs changed, gives bit for bit what a direct call on the new inputs gives; a value only
    C checks (an activation id written into the bound tensor later) is still refused at the call."""
    args = forward_args()
    call = kernels.ln_act_forward(
        args["h"], args["bias"], args["gain"], args["shift"], args["counts"], args["acts"], True, LN_EPS, args["y"],
        bind=True,
    )  # fmt: skip
    assert isinstance(call, kernels.BoundKernel)
    args["h"].copy_(torch.randn(M, B, W, generator=torch.Generator().manual_seed(3)))
    call()
    direct = dict(args, y=torch.empty(M, B, W))
    call_forward(direct)
    assert torch.equal(args["y"], direct["y"])
    args["acts"][1] = 7
    with pytest.raises(ValueError, match="refused its input: an activation id"):
        call()
    spoiled = forward_args()
    spoiled["bias"] = torch.zeros(M, W + 1)
    with pytest.raises(ValueError, match="kernel argument bias\\b"):
        kernels.ln_act_forward(
            spoiled["h"], spoiled["bias"], spoiled["gain"], spoiled["shift"], spoiled["counts"], spoiled["acts"],
            True, LN_EPS, spoiled["y"], bind=True,
        )  # fmt: skip


def test_a_bound_adam_step_takes_the_bias_corrections_per_call():
    g = torch.Generator().manual_seed(5)
    buffers = [torch.randn(10, generator=g) for _ in range(2)] + [
        torch.zeros(10),
        torch.zeros(10),
        torch.full((10,), 0.1),
    ]
    twins = [t.clone() for t in buffers]
    step = kernels.adam_step(*buffers, 0.9, 0.999, None, None, 1e-8, 0.0, bind=True)
    for k in (1, 2):
        bc1, bc2_sqrt = 1 - 0.9**k, (1 - 0.999**k) ** 0.5
        step(bc1, bc2_sqrt)
        kernels.adam_step(*twins, 0.9, 0.999, bc1, bc2_sqrt, 1e-8, 0.0)
    assert all(torch.equal(a, b) for a, b in zip(buffers, twins))


def test_flat_stack_reuses_its_buffers_but_never_a_returned_output():
    """A forward of the same parameters on the same rows reuses the first one's buffers (the plan), so what it
    saved is overwritten; the returned output is a tensor of its own. A backward given other parameters than its
    forward's is refused."""
    nets = [EvolvableMLP(3, 1, [8], "relu", output_activation=None) for _ in range(2)]
    stack = FlatStack(nets)
    g = torch.Generator().manual_seed(1)
    x1, x2 = torch.randn(2, 5, 3, generator=g), torch.randn(2, 5, 3, generator=g)
    out1, cache1 = stack.forward(stack.params, x1, save=True)
    kept = out1.clone()
    out2, cache2 = stack.forward(stack.params, x2, save=True)
    assert cache1[0][1] is cache2[0][1]  # the same buffer for h
    assert torch.equal(out1, kept) and not torch.equal(out1, out2)
    assert torch.allclose(out2[0], nets[0](x2[0]), atol=1e-5)
    other = stack.views(stack.flat.clone())
    with pytest.raises(ValueError, match="other parameters"):
        stack.backward(other, cache2, torch.ones(2, 5, 1), None)


# ------------------------------------------------------------------ LayerNorm precision
def ln_tolerance(mean: float, std: float) -> float:
    """1e-3, or 4 float32 ulps of ``mean`` in units of ``std`` where that is larger (3.1e-3 at 100/0.01, where
    torch's own float32 layer_norm is off by 1.1e-3 to 1.7e-3: see tests/test_stacked.py)."""
    return max(1e-3, 4 * float(np.spacing(np.float32(mean))) / std)


@pytest.mark.parametrize("mean, std", [(1.0, 1.0), (10.0, 0.1), (30.0, 0.01), (100.0, 0.01)])
def test_kernel_layer_norm_is_precise_at_large_mean_to_std_ratios(mean, std):
    """The kernel's LayerNorm (then relu) over each member's real units stays within float32 rounding of
    float64; padded outputs exactly 0. M=2, B=64, width 500; member 0 has 128 real units, member 1 all 500."""
    m, b, w, sizes = 2, 64, 500, [128, 500]
    counts = torch.tensor(sizes, dtype=torch.int32)
    mask = torch.arange(w)[None, :] < counts[:, None]  # (M, W)
    g = torch.Generator().manual_seed(0)
    h = ((mean + std * torch.randn(m, b, w, generator=g)) * mask[:, None, :]).float().contiguous()
    reference = torch.zeros(m, b, w, dtype=torch.float64)
    for i, n in enumerate(sizes):
        real = h[i, :, :n].double()
        mu = real.mean(-1, keepdim=True)
        var = ((real - mu) ** 2).mean(-1, keepdim=True)
        reference[i, :, :n] = torch.relu((real - mu) / torch.sqrt(var + LN_EPS))
    gain = mask.float()  # 1 on real units, 0 on padded units
    shift = torch.zeros(m, w)
    acts = torch.full((m,), ACTIVATION_IDS["relu"], dtype=torch.int32)
    y = torch.empty_like(h)
    kernels.ln_act_forward(h, torch.zeros(m, w), gain, shift, counts, acts, True, LN_EPS, y)
    real_units = mask[:, None, :].expand_as(h)
    assert torch.isfinite(y).all()
    assert (y.double() - reference)[real_units].abs().max().item() < ln_tolerance(mean, std)
    assert torch.all(y[~real_units] == 0)
