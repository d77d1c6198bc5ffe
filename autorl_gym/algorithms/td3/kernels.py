"""The C boundary of the fused backend: building ``kernels.c`` and one checked Python function per kernel.

No pointer reaches C unchecked: :func:`ln_act_forward`, :func:`ln_act_backward` and
:func:`adam_step` check every tensor's dtype, device, contiguity and shape first and
raise one ``ValueError`` naming the argument. The kernels check what only they see
cheaply (every activation id and unit count) and return an error code for a bad one,
which becomes a ``ValueError`` too. The activation ids are
:data:`autorl_gym.networks.ACTIVATION_IDS`, passed to the compiler as macros, so
Python and C read one table.

The library is compiled once per machine with the system's C++ compiler into
``$AUTORL_GYM_CACHE``, else ``~/.cache/autorl_gym``, keyed by source,
flags, compiler and CPU. Its loops run on torch's OpenMP threads.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import torch

from autorl_gym.networks import ACTIVATION_IDS

SOURCE = Path(__file__).with_name("kernels.c")
ACTIVATION_FLAGS = [f"-DAUTORL_ACT_{name.upper()}={i}" for name, i in ACTIVATION_IDS.items()] + [
    f"-DAUTORL_N_ACTIVATIONS={len(ACTIVATION_IDS)}"
]
FLAGS = [
    "-O3", "-march=native", "-fopenmp", "-fno-math-errno", "-fno-trapping-math", "-std=c++17", "-shared", "-fPIC",
    *ACTIVATION_FLAGS,
]  # fmt: skip

_P, _I64, _F, _INT = ctypes.c_void_p, ctypes.c_int64, ctypes.c_float, ctypes.c_int
_SIGNATURES = {
    "ln_act_forward": [_P] * 6 + [_I64] * 3 + [_INT, _F] + [_P] * 5 + [_I64, _P],
    "ln_act_backward": [_P] * 10 + [_I64] * 3 + [_INT] + [_P] * 6 + [_I64, _P, _P],
    "adam_step": [_P] * 5 + [_I64] + [_F] * 7,
}
_ERRORS = {
    1: f"an activation id outside 0..{len(ACTIVATION_IDS) - 1} ({ACTIVATION_IDS})",
    2: "a member's unit count outside 0..W",
}


def find_cxx_compiler() -> str | None:
    """The C++ compiler for the fused kernels (``$CXX``, g++, c++, clang++), or None."""
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def cache_dir() -> Path:
    """Where built kernels are kept: ``$AUTORL_GYM_CACHE``, else ``~/.cache/autorl_gym``."""
    return Path(os.environ.get("AUTORL_GYM_CACHE", Path.home() / ".cache" / "autorl_gym"))


def _cpu_key() -> str:
    """What ``-march=native`` depends on: the CPU's feature flags (where /proc/cpuinfo exists)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor()


@functools.cache
def load_kernels() -> ctypes.CDLL:
    """The compiled ``kernels.c`` (compiled on first use; cached by source, flags, compiler and CPU).

    Raises RuntimeError, naming what is missing, when no C++ compiler is found,
    the compile fails or the cache folder cannot be written.
    """
    compiler = find_cxx_compiler()
    if compiler is None:
        raise RuntimeError(
            "trainer='fused' needs a C++ compiler for its kernels, and none was found ($CXX, g++, c++, clang++); "
            "install one (e.g. apt install g++) or use trainer='stacked'"
        )
    source = SOURCE.read_bytes()
    key = hashlib.sha256(b"\0".join([source, " ".join(FLAGS).encode(), compiler.encode(), _cpu_key().encode()]))
    target = cache_dir() / f"kernels-{key.hexdigest()[:16]}.so"
    try:
        if not target.exists():
            _build(compiler, target)
        lib = ctypes.CDLL(str(target))
    except OSError as error:  # an unwritable cache folder, a broken library file
        raise RuntimeError(
            f"building or loading the fused kernels at {target} failed ({error}); "
            "set AUTORL_GYM_CACHE to a writable folder"
        ) from error
    for name, argtypes in _SIGNATURES.items():
        getattr(lib, name).argtypes = argtypes
        getattr(lib, name).restype = ctypes.c_int
    return lib


def _build(compiler: str, target: Path) -> None:
    """Compile ``kernels.c`` to ``target``: to a temporary name first, then renamed, so a concurrent
    or interrupted build never leaves a partial file."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        result = subprocess.run([compiler, *FLAGS, "-x", "c++", str(SOURCE), "-o", tmp], capture_output=True, text=True)
        if result.returncode != 0:
            raise RuntimeError(f"compiling {SOURCE} with {compiler} failed:\n{result.stderr[-2000:]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _ptr(name: str, t: torch.Tensor | None, shape: tuple[int, ...] | None, dtype=torch.float32) -> int | None:
    """``t``'s data pointer after checking it (``None`` passes as NULL where ``shape`` is None too)."""
    if t is None:
        if shape is None:
            return None
        raise ValueError(f"kernel argument {name} is required (shape {shape})")
    # the cheapest form of each check (about 1 us per tensor here; t.device would cost as much again)
    if t.dtype is not dtype or not t.is_cpu or not t.is_contiguous() or t.shape != shape:
        raise ValueError(
            f"kernel argument {name}: expected a contiguous {dtype} CPU tensor of shape {shape}, "
            f"got {t.dtype} on {t.device}, shape {tuple(t.shape)}, contiguous={t.is_contiguous()}"
        )
    return t.data_ptr()


def _opt(t: torch.Tensor | None, shape: tuple[int, ...]) -> tuple[int, ...] | None:
    return None if t is None else shape


def _raise_on(code: int, kernel: str) -> None:
    if code != 0:
        raise ValueError(f"fused kernel {kernel} refused its input: {_ERRORS.get(code, f'error code {code}')}")


class BoundKernel:
    """One kernel call whose arguments were checked once: calling it runs the kernel on the same tensors again
    (the checked functions below run theirs once, or with ``bind=True`` return it).

    A training phase calls each kernel at each update on the same buffers; checking and converting some twenty
    arguments per call costs more than the kernel itself at a small network's shapes. The bound call keeps its
    tensors alive, so its pointers stay valid; what the tensors hold may change between calls (it is read then).
    ``tail``: arguments that change per call, appended at each call (:func:`adam_step`'s step-dependent scalars).
    """

    def __init__(self, name: str, args: list, tensors: tuple) -> None:
        self.name = name
        self._fn = getattr(load_kernels(), name)
        self._args = tuple(args)
        self._tensors = tensors  # keeps the buffers behind the pointers alive

    def __call__(self, *tail) -> None:
        _raise_on(self._fn(*self._args, *tail), self.name)


def ln_act_forward(
    h: torch.Tensor,
    bias: torch.Tensor,
    gain: torch.Tensor,
    shift: torch.Tensor,
    counts: torch.Tensor,
    acts: torch.Tensor,
    layer_norm: bool,
    eps: float,
    y: torch.Tensor | None = None,
    mean: torch.Tensor | None = None,
    rstd: torch.Tensor | None = None,
    head_w: torch.Tensor | None = None,
    head_b: torch.Tensor | None = None,
    head_out: torch.Tensor | None = None,
    bind: bool = False,
) -> BoundKernel | None:
    """Per row: ``y = act(LayerNorm(h + bias) * gain + shift)`` over each member's ``counts[m]`` real units
    (``kernels.c`` documents it). ``h`` ``(M, B, W)``; ``bias``, ``gain``, ``shift`` ``(M, W)``; ``counts``,
    ``acts`` int32 ``(M,)``; ``mean``, ``rstd`` ``(M, B)``; head: ``head_w`` ``(M, K, W)``, ``head_b`` ``(M, K)``,
    ``head_out`` ``(M, B, K)`` (all three or none). ``bind``: check now and return the call as a
    :class:`BoundKernel` instead of running it."""
    m, b, w = h.shape if h.dim() == 3 else (-1, -1, -1)
    k = head_w.shape[1] if head_w is not None and head_w.dim() == 3 else 0
    args = [
        _ptr("h", h, (m, b, w)),
        _ptr("bias", bias, (m, w)),
        _ptr("gain", gain, (m, w)),
        _ptr("shift", shift, (m, w)),
        _ptr("counts", counts, (m,), torch.int32),
        _ptr("acts", acts, (m,), torch.int32),
        m,
        b,
        w,
        int(layer_norm),
        eps,
        _ptr("y", y, _opt(y, (m, b, w))),
        _ptr("mean", mean, _opt(mean, (m, b))),
        _ptr("rstd", rstd, _opt(rstd, (m, b))),
        _ptr("head_w", head_w, _opt(head_w, (m, k, w))),
        _ptr("head_b", head_b, _opt(head_w, (m, k))),
        k,
        _ptr("head_out", head_out, _opt(head_w, (m, b, k))),
    ]
    tensors = (h, bias, gain, shift, counts, acts, y, mean, rstd, head_w, head_b, head_out)
    call = BoundKernel("ln_act_forward", args, tensors)
    return call if bind else call()


def ln_act_backward(
    dy: torch.Tensor | None,
    y: torch.Tensor | None,
    h: torch.Tensor,
    bias: torch.Tensor,
    mean: torch.Tensor | None,
    rstd: torch.Tensor | None,
    gain: torch.Tensor,
    shift: torch.Tensor,
    counts: torch.Tensor,
    acts: torch.Tensor,
    layer_norm: bool,
    dh: torch.Tensor,
    dgain: torch.Tensor | None = None,
    dshift: torch.Tensor | None = None,
    dbias: torch.Tensor | None = None,
    d_head: torch.Tensor | None = None,
    head_w: torch.Tensor | None = None,
    g_head_w: torch.Tensor | None = None,
    g_head_b: torch.Tensor | None = None,
    bind: bool = False,
) -> BoundKernel | None:
    """``dh`` ``(M, B, W)`` from ``dy`` (or, with a head, from ``d_head`` ``(M, B, K)`` through ``head_w``), and the
    gain, shift, bias and head gradients where given (``kernels.c`` documents it); shapes and ``bind`` as
    :func:`ln_act_forward`."""
    m, b, w = h.shape if h.dim() == 3 else (-1, -1, -1)
    k = head_w.shape[1] if head_w is not None and head_w.dim() == 3 else 0
    stats = (m, b) if layer_norm else None
    args = [
        _ptr("dy", dy, None if d_head is not None else (m, b, w)),
        _ptr("y", y, _opt(y, (m, b, w))),
        _ptr("h", h, (m, b, w)),
        _ptr("bias", bias, (m, w)),
        _ptr("mean", mean, stats),
        _ptr("rstd", rstd, stats),
        _ptr("gain", gain, (m, w)),
        _ptr("shift", shift, (m, w)),
        _ptr("counts", counts, (m,), torch.int32),
        _ptr("acts", acts, (m,), torch.int32),
        m,
        b,
        w,
        int(layer_norm),
        _ptr("dh", dh, (m, b, w)),
        _ptr("dgain", dgain, _opt(dgain, (m, w))),
        _ptr("dshift", dshift, _opt(dgain, (m, w))),
        _ptr("dbias", dbias, _opt(dbias, (m, w))),
        _ptr("d_head", d_head, _opt(d_head, (m, b, k))),
        _ptr("head_w", head_w, _opt(d_head, (m, k, w))),
        k,
        _ptr("g_head_w", g_head_w, _opt(g_head_w, (m, k, w))),
        _ptr("g_head_b", g_head_b, _opt(g_head_w, (m, k))),
    ]
    tensors = (dy, y, h, bias, mean, rstd, gain, shift, counts, acts, dh, dgain, dshift, dbias, d_head, head_w,
               g_head_w, g_head_b)  # fmt: skip
    call = BoundKernel("ln_act_backward", args, tensors)
    return call if bind else call()


def adam_step(
    params: torch.Tensor,
    grad: torch.Tensor,
    exp_avg: torch.Tensor,
    exp_avg_sq: torch.Tensor,
    lr: torch.Tensor,
    beta1: float,
    beta2: float,
    bc1: float | None,
    bc2_sqrt: float | None,
    eps: float,
    clip: float,
    bind: bool = False,
) -> BoundKernel | None:
    """One Adam step over flat buffers ``(n,)`` with a learning rate per element; gradients first clamped to
    ``+-clip`` when ``clip > 0``. ``1 - beta`` is computed here in double, as torch does. ``bind``: the checked
    call without the bias corrections, which each call then passes (``call(bc1, bc2_sqrt)``)."""
    n = (params.numel(),)
    args = [
        _ptr("params", params, n),
        _ptr("grad", grad, n),
        _ptr("exp_avg", exp_avg, n),
        _ptr("exp_avg_sq", exp_avg_sq, n),
        _ptr("lr", lr, n),
        n[0],
        beta2,
        1 - beta1,
        1 - beta2,
        eps,
        clip,
    ]
    call = BoundKernel("adam_step", args, (params, grad, exp_avg, exp_avg_sq, lr))
    return call if bind else call(bc1, bc2_sqrt)
