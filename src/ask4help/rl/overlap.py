"""Overlapped rollouts (``PPOConfig.overlap``): the next rollout is collected in a second process
while this one's PPO update runs, so both cores work.

On a CPU the rollout (task engine, frozen agent, policy forward) and the update take about the same
time for Ask4Help (BENCHMARKS.md), and one process leaves the second core idle. With ``overlap``
the trainer forks one **rollout process** in its first :meth:`PPOTrainer.train` call (each DD-PPO
rank its own); it holds a copy of everything the rollout touches (envs, recurrent state, the action
generator, ...) and collects rollout ``k + 1`` with the weights update ``k`` starts from while the
trainer runs update ``k`` on rollout ``k``: one update of policy lag, as Sample Factory's APPO or
IMPALA's actors have. PPO's ratio is taken
against the log-probabilities the rollout stored, so the behaviour policy's lag is corrected for;
the clipped step starts one update away from it. Threads were measured first and dropped: the
GIL serialises the two halves' Python (1.0-1.3x at 16 envs, BENCHMARKS.md).

The process lives as long as the trainer (``close()``, ``resume()`` and ``reset_envs()`` stop it),
so envs that cannot save their state still continue across ``train`` calls.

Determinism and exact resume: before every checkpoint, and at the end of ``train``, the pipeline
is drained (nothing in flight) and the rollout process's state is copied back into the trainer
(:meth:`ask4help.rl.state.RolloutState.snapshot`), so the checkpoint is what a sequential trainer's
would be; the first rollout after a drain acts with the current weights. A resumed run drains at the
same points, so it continues exactly (same machine). A ``train(until_update=...)`` call also
ends drained, so a run cut into calls elsewhere than at its checkpoints is another (deterministic)
run than one call. The update's minibatch order comes from its
own generator (``rng/update`` in the checkpoint), the actions from the rollout's.

Written by hand (one pipe, one process) because the libraries that do this (Sample Factory, TorchRL's
``MultiaSyncDataCollector``, RLlib) bring their own trainers, envs and configs; ours keeps
:class:`PPOTrainer` and its checkpoints. Needs ``fork`` (Linux, macOS) and a CPU policy.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import traceback
import weakref
from collections.abc import Callable

import numpy as np
import torch

from ask4help.errors import Ask4HelpError
from ask4help.rl.buffer import RolloutBuffer
from ask4help.rl.state import RolloutState

#: one rollout with the policy's current weights: ``() -> (buffer, the finished episodes' metrics)``
Collect = Callable[[], tuple[RolloutBuffer, list[dict]]]


class RolloutProcessError(Ask4HelpError):
    """The rollout process failed or died."""


def check_supported(device: torch.device) -> None:
    """One-line errors for setups overlap cannot serve."""
    if device.type != "cpu":
        raise Ask4HelpError(
            f"overlapped rollouts run in a forked CPU process; the policy is on {device}: leave --overlap off on a GPU"
        )
    if "fork" not in mp.get_all_start_methods():
        raise Ask4HelpError(
            "overlapped rollouts need the 'fork' start method, which this platform lacks: leave --overlap off"
        )


def _weights(module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def _buffer_to_numpy(buf: RolloutBuffer) -> dict:
    out = {}
    for f in dataclasses.fields(buf):
        v = getattr(buf, f.name)
        if isinstance(v, dict):
            out[f.name] = {k: t.numpy() for k, t in v.items()}
        else:
            out[f.name] = None if v is None else v.numpy()
    return out


def _buffer_from_numpy(d: dict) -> RolloutBuffer:
    kw = {}
    for k, v in d.items():
        if isinstance(v, dict):
            kw[k] = {n: torch.from_numpy(a) for n, a in v.items()}
        else:
            kw[k] = None if v is None else torch.from_numpy(v)
    return RolloutBuffer(**kw)


def _serve(conn, parent_end, policy: torch.nn.Module, collect: Collect, state: RolloutState, threads: int) -> None:
    """The rollout process (its forked copy of the trainer's policy, rollout and state): answer
    ``collect``, ``state`` and ``stop`` until told to stop or the trainer's end of the pipe closes."""
    parent_end.close()  # so that the trainer's death reads here as EOF
    torch.set_num_threads(threads)  # one core's work, whatever the trainer's setting
    try:
        while True:
            try:
                msg, payload = conn.recv()
            except EOFError:
                return
            if msg == "collect":
                policy.load_state_dict({k: torch.from_numpy(v) for k, v in payload.items()})
                buf, finished = collect()
                conn.send(("rollout", (_buffer_to_numpy(buf), finished, state.global_step)))
            elif msg == "state":
                conn.send(("state", state.snapshot()))
            elif msg == "stop":
                return
    except BaseException as e:  # noqa: BLE001 - reported to the trainer, which raises it
        traceback.print_exc()  # the whole story on stderr; the trainer's error is its last line
        try:
            conn.send(("error", f"{type(e).__name__}: {' '.join(str(e).split())[:300]}"))
        except OSError:
            pass
    finally:
        conn.close()


class RolloutProcess:
    """The forked rollout process of one trainer (see the module docstring): it runs ``collect``
    on its copy of ``policy`` and ``state`` (``threads`` torch threads) and ships ``state`` back."""

    def __init__(
        self,
        policy: torch.nn.Module,
        collect: Collect,
        state: RolloutState,
        threads: int = 1,
        name: str = "ask4help-rollout",
    ):
        ctx = mp.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_serve, args=(child, self.conn, policy, collect, state, threads), daemon=True, name=name
        )
        self.proc.start()
        child.close()
        self.in_flight = False
        self.synced = False  # whether the trainer got the process's state since the last rollout
        # a trainer dropped without close() drops this object, which stops its process
        self._finalizer = weakref.finalize(self, RolloutProcess._stop, self.conn, self.proc)

    @staticmethod
    def _stop(conn, proc) -> None:
        try:
            conn.send(("stop", None))
        except (OSError, ValueError):
            pass
        proc.join(timeout=5)
        if proc.is_alive():
            proc.kill()
            proc.join()

    @property
    def alive(self) -> bool:
        return self.proc.is_alive()

    def request(self, policy: torch.nn.Module) -> None:
        """Start the next rollout with ``policy``'s current weights."""
        self._send(("collect", _weights(policy)))
        self.in_flight = True

    def receive(self) -> tuple[RolloutBuffer, list[dict], int]:
        """The rollout in flight: ``(buffer, its finished episodes' metrics, the frames counter after it)``."""
        buf, finished, step = self._recv("rollout")
        self.in_flight, self.synced = False, False
        return _buffer_from_numpy(buf), finished, step

    def sync_into(self, state: RolloutState) -> None:
        """Copy the rollout process's state (envs, recurrent state, RNGs, ...) into the trainer's
        ``state`` (nothing may be in flight)."""
        if self.in_flight:
            raise RuntimeError("sync_into with a rollout in flight")
        self._send(("state", None))
        state.restore(self._recv("state"))
        self.synced = True

    def close(self) -> None:
        """Stop the process (at once when a rollout is in flight: an error path; else within 5 s)."""
        self._finalizer.detach()
        if self.in_flight:
            self.proc.kill()
            self.proc.join()
        else:
            RolloutProcess._stop(self.conn, self.proc)
        self.conn.close()

    def _send(self, msg) -> None:
        try:
            self.conn.send(msg)
        except (OSError, ValueError) as e:
            raise RolloutProcessError(f"the rollout process is gone ({self._exit()}): {e}") from None

    def _recv(self, expect: str):
        try:
            kind, payload = self.conn.recv()
        except (EOFError, OSError):
            raise RolloutProcessError(f"the rollout process died ({self._exit()})") from None
        if kind == "error":
            raise RolloutProcessError(f"the rollout process failed: {payload} (its traceback is above, on stderr)")
        if kind != expect:
            raise RolloutProcessError(f"the rollout process answered {kind!r}, expected {expect!r}")
        return payload

    def _exit(self) -> str:
        self.proc.join(timeout=1)
        code = self.proc.exitcode
        return "still running" if code is None else f"exit code {code}"


def update_generator_seed(seed: int, rank: int) -> int:
    """The seed of the update's own generator under overlap (minibatch orders), apart from the
    rollout's (actions)."""
    return int(np.random.SeedSequence([seed, rank, 0x0FE1]).generate_state(1)[0])


__all__ = ["Collect", "RolloutProcess", "RolloutProcessError", "check_supported", "update_generator_seed"]
