"""A compiled masked GRU for training on CPU: the recurrent replay of every PPO and DAgger update.

Why hand-written: on CPU at our sizes (4-64 envs, 128 units) the unrolled GRU of
:mod:`ask4help.rl.recurrent` costs ~40 dispatched torch ops per time step (forward, autograd's
backward, the gradient bookkeeping), 150-270 us a step, while the arithmetic is a few us: the
PPO update was 55-70% of an Ask4Help training iteration, most of it this replay (BENCHMARKS.md).
``nn.GRU`` cannot reset its state inside a sequence (its CPU training path took 8.4 ms for a
(64, 4) forward + backward without resets, the unrolled GRU 10-12 ms and this kernel 2.7 ms),
``torch.jit.script`` of the loop was
slower (0.5-0.9x) and ``torch.compile`` too (0.87x, BENCHMARKS.md). No library we could find has a
masked-reset GRU sequence kernel for CPU. So ``csrc/masked_gru.cpp`` runs the time loop in C++,
calling ATen for the matrix products and the vectorised sigmoid / tanh and plain loops for the
rest, with an analytic backward (one pass back in time, the weight gradients as one matrix
product at the end). Measured: 3.8x faster forward + backward at (T=64, B=4), 2x at (64, 16).

It is built on first use with ``torch.utils.cpp_extension`` (the system's C++ compiler and the
``ninja`` package; about 30 s once per machine, cached in torch's extensions folder, shared by
every process, rebuilt when the source changes; a build killed half-way does not block the next,
see :func:`_build`). ``ASK4HELP_GRU_KERNEL`` chooses:

- ``auto`` (the default): use it when it builds; if it cannot be built (no compiler), say why
  once on stderr and use the pure-torch path (the same maths; float rounding differs in the 7th
  digit, tested).
- ``cpp``: it must build; a failure is an error.
- ``python``: never build or use it.

It serves float32 CPU tensors with more than one time step, and one-step calls inside
:func:`acting` (the trainers' rollouts: a one-step ``nn.GRU`` call on CPU took ~260 us at 16
envs, the kernel a fraction of that); everything else (CUDA, float64, acting one step at a time
in evaluation, whose numbers stay those of the torch path bit for bit) keeps the torch path. :func:`main`
builds it and says whether it is
in use (``make`` runs it at set-up: ``python -c "from ask4help.rl.gru_kernel import main; main()"``).
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from ask4help.errors import Ask4HelpError

MODES = ("auto", "cpp", "python")
ENV_VAR = "ASK4HELP_GRU_KERNEL"
SOURCE = Path(__file__).with_name("csrc") / "masked_gru.cpp"

_lock = threading.Lock()
_mode_override: str | None = None
_acting = 0  # > 0 inside acting(): one-step calls take the kernel too
_module = None  # the built extension, once loaded
_failure: str | None = None  # why it could not be built (auto mode), once known
_warned = False


class GRUKernelError(Ask4HelpError, RuntimeError):
    """The compiled kernel was required (``ASK4HELP_GRU_KERNEL=cpp``) and could not be built."""


def mode() -> str:
    """The current mode: a :func:`use` override, else ``$ASK4HELP_GRU_KERNEL``, else ``auto``."""
    if _mode_override is not None:
        return _mode_override
    value = os.environ.get(ENV_VAR, "auto").strip().lower() or "auto"
    if value not in MODES:
        raise GRUKernelError(f"{ENV_VAR}={value!r}: expected one of {', '.join(MODES)}")
    return value


@contextmanager
def use(new_mode: str) -> Iterator[None]:
    """Run a block with another mode (tests and benchmarks compare the two paths)."""
    global _mode_override
    if new_mode not in MODES:
        raise ValueError(f"gru kernel mode {new_mode!r}: expected one of {', '.join(MODES)}")
    old, _mode_override = _mode_override, new_mode
    try:
        yield
    finally:
        _mode_override = old


@contextmanager
def acting() -> Iterator[None]:
    """Let one-step calls (a rollout acting one step at a time) take the kernel too. The trainers
    wrap their rollouts in it; evaluation does not, so its numbers stay the torch path's."""
    global _acting
    _acting += 1
    try:
        yield
    finally:
        _acting -= 1


NAME = "ask4help_masked_gru"


def build_directory() -> Path:
    """Where the kernel is built and cached: in torch's extensions folder (``TORCH_EXTENSIONS_DIR``),
    one folder per Python and torch version."""
    from torch.utils.cpp_extension import get_default_build_root

    version = f"py{sys.version_info.major}{sys.version_info.minor}_torch{torch.__version__}"
    return Path(os.environ.get("TORCH_EXTENSIONS_DIR") or get_default_build_root()) / version / NAME


def _build():
    """Build (or load the cached) kernel. torch marks a build with a ``lock`` file that a process
    killed while holding it leaves behind, and every later process then waits for it forever (every
    process's first load runs ninja under it, even when nothing is to be built). So a build here first
    takes an ``flock`` on the folder (the kernel releases it when its holder dies): whoever holds it
    is the only one inside torch's lock, so a ``lock`` file found then was left by a dead process and
    is removed."""
    import fcntl

    from torch.utils.cpp_extension import load

    folder = build_directory()
    folder.mkdir(parents=True, exist_ok=True)
    path = os.environ.get("PATH", "")
    try:  # the ninja of the pip package, found even when the venv is not activated
        import ninja

        os.environ["PATH"] = ninja.BIN_DIR + os.pathsep + path
    except ImportError:
        pass
    try:
        with open(folder / "ask4help.flock", "a") as held:
            fcntl.flock(held, fcntl.LOCK_EX)
            (folder / "lock").unlink(missing_ok=True)  # torch's, left by a process killed mid-build
            return load(
                name=NAME, sources=[str(SOURCE)], extra_cflags=["-O3"], build_directory=str(folder), verbose=False
            )
    finally:
        os.environ["PATH"] = path


def kernel():
    """The built extension, or ``None`` when the mode is ``python`` or (``auto``) it cannot be built."""
    global _module, _failure, _warned
    current = mode()
    if current == "python":
        return None
    if _module is not None:
        return _module
    if _failure is not None and current == "auto":
        return None
    with _lock:
        if _module is None and (_failure is None or current == "cpp"):
            try:
                _module = _build()
                _failure = None
            except Exception as exc:  # noqa: BLE001 - any build failure means the torch path
                first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                _failure = f"{type(exc).__name__}: {first_line}"
    if _module is not None:
        return _module
    if current == "cpp":
        raise GRUKernelError(
            f"the compiled masked GRU could not be built ({_failure}); "
            f"unset {ENV_VAR} to fall back to the pure-torch GRU"
        )
    if not _warned:
        _warned = True
        print(
            f"ask4help: the compiled masked GRU could not be built ({_failure}); training uses the "
            f"pure-torch GRU (the same maths, slower; set {ENV_VAR}=python to silence)",
            file=sys.stderr,
        )
    return None


def applies(x: torch.Tensor, state: torch.Tensor, gru: torch.nn.GRU) -> bool:
    """Whether the kernel serves this call: a one-layer biased unidirectional GRU, float32 on CPU,
    more than one step or inside :func:`acting` (the caller checks the layout)."""
    w = gru.weight_hh_l0
    return (
        (x.shape[0] > 1 or _acting > 0)
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and state.dtype == torch.float32
        and w.dtype == torch.float32
        and w.device.type == "cpu"
        and gru.num_layers == 1
        and gru.bias
        and not gru.bidirectional
        and gru.proj_size == 0
    )


def _forward(gi, h0, keep, w_hh, b_hh):
    """The kernel's forward: (out, and what its backward needs)."""
    return _module.forward(gi.contiguous(), h0.contiguous(), keep, w_hh.contiguous(), b_hh.contiguous())


class _MaskedGRUFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, gi, h0, keep, w_hh, b_hh):  # noqa: D102 - see masked_gru_compiled
        out, hprev, rz, n, hn = _forward(gi, h0, keep, w_hh, b_hh)
        ctx.save_for_backward(hprev, rz, n, hn, keep, w_hh)
        return out

    @staticmethod
    def backward(ctx, gout):  # noqa: D102
        hprev, rz, n, hn, keep, w_hh = ctx.saved_tensors
        dgi, dh0, dw, db = _module.backward(gout.contiguous(), hprev, rz, n, hn, keep, w_hh.contiguous())
        return dgi, dh0, None, dw, db


def masked_gru_compiled(
    gru: torch.nn.GRU, x: torch.Tensor, state: torch.Tensor, keep: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``gru`` over ``x`` (T, B, F) from ``state`` (1, B, H), the state multiplied by ``keep``
    (T, B) before each step, on the compiled kernel (call :func:`kernel` first). Returns
    ``(out (T, B, H), new_state (1, B, H))`` as :func:`ask4help.rl.recurrent.masked_gru`."""
    gi = torch.nn.functional.linear(x, gru.weight_ih_l0, gru.bias_ih_l0)  # (T, B, 3H): one matmul
    keep = keep.to(torch.float32).contiguous()
    if not (torch.is_grad_enabled() and (gi.requires_grad or state.requires_grad)):
        with torch.no_grad():  # acting or a refresh: the forward alone, nothing kept for a backward
            out = _forward(gi, state[0], keep, gru.weight_hh_l0, gru.bias_hh_l0)[0]
        return out, out[-1:]
    out = _MaskedGRUFunction.apply(gi, state[0], keep, gru.weight_hh_l0, gru.bias_hh_l0)
    return out, out[-1:]


def main() -> None:
    """Build the kernel now and say whether training will use it (``make`` calls this at set-up);
    exits 1 when ``ASK4HELP_GRU_KERNEL=cpp`` and it cannot be built."""
    try:
        ext = kernel()
    except GRUKernelError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    if ext is None:
        print(f"ask4help: the pure-torch masked GRU is in use ({ENV_VAR}={mode()})")
    else:
        print("ask4help: the compiled masked GRU is built and in use")


__all__ = ["ENV_VAR", "GRUKernelError", "MODES", "acting", "applies", "kernel", "masked_gru_compiled", "mode", "use"]
