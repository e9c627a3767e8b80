"""The success predictor: an optional Ask4Help input that the paper never mentions.

The official Ask4Help code feeds the policy the output of a *frozen* success predictor: a GRU
over the frozen agent's beliefs and an MLP (512 -> 128 -> 32 -> 8 -> 1, ReLUs) whose sigmoid is
the probability that the current episode will eventually succeed. Its training code was never
released; this module supplies one:

1. **Data** (:func:`collect_episodes`): the frozen agent acts alone (no expert) on ``train-ask``
   scenes, several envs batched in a :class:`~ask4help.help.loop.HelpVectorEnv` with every help
   decision AGENT. Per episode we record the belief sequence the help loop would show a helper
   (one belief per decision, i.e. ``episode_length`` of them) and the episode's success. The label
   of every step is the episode's eventual success.
2. **Training** (:func:`fit_success_predictor`): BCE on every step (optionally class-balanced with
   ``pos_weight``), Adam, minibatches of whole episodes (packed sequences); a held-out part of the
   train-ask episodes chooses the epoch (lowest holdout BCE) and stops training early.
3. **Metrics** (``ask4help.evaluation.success_predictor``, which also holds the whole
   collect-fit-measure run, ``train_success_predictor``): ROC AUC per step and per episode at its
   last step, accuracy at 0.5 and the base rates, on the fixed ``val`` episodes (never used for
   training or model choice).
4. **Files**: :func:`save_success_predictor` / :func:`load_success_predictor` (kind
   ``"success-predictor"``; the belief size, and the frozen agent's weights checksum so a
   predictor is never used with an agent whose beliefs it was not trained on).

In the help loop, pass the loaded predictor as ``HelpVectorEnv(..., success_predictor=p)``: it
calls :meth:`SuccessPredictor.initial_state` and :meth:`SuccessPredictor.step`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from ask4help.agents.base import FrozenAgent, freeze, weights_checksum
from ask4help.checkpoint import load_checkpoint, save_checkpoint
from ask4help.config import HelpLoopConfig, SuccessPredictorConfig, from_dict, to_dict
from ask4help.errors import Ask4HelpError, CheckpointError
from ask4help.experts.base import Expert
from ask4help.rl.recurrent import masked_gru
from ask4help.shipped import record_path
from ask4help.tasks import Task

SUCCESS_PREDICTOR_KIND = "success-predictor"
TRAIN_SPLIT = "train-ask"
EVAL_SPLIT = "val"
MODEL_FIELDS = ("hidden_size", "mlp_sizes")  # the SuccessPredictorConfig fields that shape the model


# --------------------------------------------------------------------------- model
class SuccessPredictor(nn.Module):
    """GRU over the frozen agent's beliefs, MLP head -> one logit (sigmoid: P(eventual success))."""

    def __init__(self, belief_size: int, cfg: SuccessPredictorConfig = SuccessPredictorConfig()):
        super().__init__()
        self.belief_size = int(belief_size)
        self.hidden_size = int(cfg.hidden_size)
        self.mlp_sizes = tuple(int(h) for h in cfg.mlp_sizes)
        self.gru = nn.GRU(self.belief_size, self.hidden_size)  # time-major, like every GRU here
        layers: list[nn.Module] = []
        width = self.hidden_size
        for h in self.mlp_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 1))
        self.head = nn.Sequential(*layers)
        for name, p in self.gru.named_parameters():
            (nn.init.orthogonal_ if "weight" in name else nn.init.zeros_)(p)

    def model_config(self) -> dict:
        """What rebuilds this model (stored as the checkpoint's ``model_config``)."""
        return {"belief_size": self.belief_size, "hidden_size": self.hidden_size, "mlp_sizes": list(self.mlp_sizes)}

    def initial_state(self, batch_size: int) -> torch.Tensor:
        return torch.zeros(1, batch_size, self.hidden_size, device=self.head[-1].weight.device)

    @torch.no_grad()
    def step(
        self, beliefs: torch.Tensor, state: torch.Tensor, episode_start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One help-loop step for a batch: beliefs (B, H), state (1, B, hidden), episode_start (B,)
        (the state is zeroed there first) -> (probability (B,), new state)."""
        x = beliefs.float().unsqueeze(0)
        start = torch.as_tensor(episode_start, device=x.device).reshape(1, -1)
        out, new_state = masked_gru(self.gru, x, state, start)
        return torch.sigmoid(self.head(out[0]).squeeze(-1)), new_state

    def forward(self, beliefs: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Training: a padded batch of whole episodes, beliefs (B, T, H) and lengths (B,), each
        from its episode start -> logits (B, T) (entries past an episode's length are 0)."""
        lengths = torch.as_tensor(lengths, dtype=torch.int64).cpu()
        packed = pack_padded_sequence(beliefs.float(), lengths, batch_first=True, enforce_sorted=False)
        out, _ = self.gru(packed)
        out, _ = pad_packed_sequence(out, batch_first=True, total_length=beliefs.shape[1])
        mask = _mask(lengths, beliefs.shape[1]).to(out.device)
        return self.head(out).squeeze(-1) * mask


def _mask(lengths: torch.Tensor, total: int) -> torch.Tensor:
    return (torch.arange(total)[None, :] < torch.as_tensor(lengths)[:, None]).float()


# --------------------------------------------------------------------------- data
@dataclass(eq=False)  # numpy fields: compare by identity
class EpisodeBeliefs:
    """One episode of the frozen agent acting alone: the beliefs it showed at each decision."""

    beliefs: np.ndarray  # (episode_length, belief_size) float32
    success: bool
    scene_id: str = ""
    episode_id: str = ""

    @property
    def length(self) -> int:
        return int(self.beliefs.shape[0])


class _NoExpert(Expert):
    """Collection runs the agent alone; an expert query would be a bug."""

    name = "none"

    def act(self, env) -> int:
        raise RuntimeError("success-predictor data collection must never query an expert")


def collect_episodes(
    agent: FrozenAgent,
    task_obj: Task,
    split: str = TRAIN_SPLIT,
    num_episodes: int | None = None,
    episodes: Sequence | None = None,
    num_envs: int = 16,
    seed: int = 0,
    agent_argmax: bool = False,
) -> list[EpisodeBeliefs]:
    """Run the frozen ``agent`` alone on ``split`` and record each episode's beliefs and success.

    Either ``num_episodes`` episodes sampled from the split's scenes (seeded), or the given fixed
    ``episodes`` (each exactly once), through the one episode runner (``help/runner.py``): every
    env has a fixed quota of episodes, its first ones, so long (often failing) episodes are not
    under-sampled. The result is in a deterministic order.
    """
    from ask4help.help.loop import HelpVectorEnv
    from ask4help.help.per_env_engine import PerEnvEngine
    from ask4help.help.runner import interleave, run_episodes
    from ask4help.help.terms import AGENT

    if (num_episodes is None) == (episodes is None):
        raise ValueError("collect_episodes needs exactly one of num_episodes and episodes")
    total = len(episodes) if episodes is not None else int(num_episodes)
    if total < 1:
        raise Ask4HelpError(f"need at least 1 episode to collect, got {total}")
    n = max(1, min(int(num_envs), total))
    envs = [task_obj.env(split, i) for i in range(n)]
    schedule = None
    if episodes is not None:
        schedule = [list(episodes)[i::n] for i in range(n)]
        quota = [len(c) for c in schedule]
    else:  # each env draws its own episodes, seeded by the loop's reset
        quota = [total // n + (i < total % n) for i in range(n)]
    engine = PerEnvEngine(envs, _NoExpert(), schedule, task_obj.episode_resetter(split))
    venv = HelpVectorEnv(
        engine,
        agent,
        loop=HelpLoopConfig(agent_argmax=agent_argmax),
        obs_to_tensor=task_obj.obs_to_tensor,
        log_by_config=False,
    )
    # the beliefs of each env's episodes, cut at episode starts (the loop resets an env itself, so
    # an episode's first observation is the one seen with episode_start set)
    seqs: list[list[tuple[list[np.ndarray], tuple[str, str]]]] = [[] for _ in range(n)]

    def record(loop, obs, episode_start):
        for i in range(n):
            if episode_start[i]:
                ep = getattr(loop.envs[i].unwrapped, "episode", None)
                seqs[i].append(([], (getattr(ep, "scene_id", ""), getattr(ep, "episode_id", ""))))
            seqs[i][-1][0].append(obs["beliefs"][i])

    try:
        per_env = run_episodes(venv, quota, lambda obs, start: np.full(n, AGENT, dtype=np.int64), seed, record)
    finally:
        venv.close()
    done_eps: list[list[EpisodeBeliefs]] = []
    for i in range(n):
        eps = []
        for metrics, (beliefs, ids) in zip(per_env[i], seqs[i]):
            if int(metrics["episode_length"]) != len(beliefs):  # the loop's contract; a mismatch would mislabel steps
                raise RuntimeError(
                    f"env {i}: episode of {int(metrics['episode_length'])} steps but {len(beliefs)} beliefs"
                )
            eps.append(EpisodeBeliefs(np.stack(beliefs).astype(np.float32), bool(metrics["success"] == 1.0), *ids))
        done_eps.append(eps)
    # interleave env by env: episode k of every env, then k + 1 (stable, seed-determined order)
    return interleave(done_eps)


def pad_episodes(episodes: Sequence[EpisodeBeliefs]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(beliefs (B, T, H), lengths (B,), labels (B,)) for a list of episodes, zero-padded."""
    lengths = torch.tensor([e.length for e in episodes], dtype=torch.int64)
    h = episodes[0].beliefs.shape[1]
    x = torch.zeros(len(episodes), int(lengths.max()), h)
    for i, e in enumerate(episodes):
        x[i, : e.length] = torch.from_numpy(e.beliefs)
    labels = torch.tensor([float(e.success) for e in episodes])
    return x, lengths, labels


def split_holdout(episodes: Sequence[EpisodeBeliefs], fraction: float, seed: int, by_scene: bool = False):
    """A seeded random (train, holdout) split of episodes, both parts non-empty. ``by_scene``:
    whole scenes are held out (about ``fraction`` of the episodes), so model choice rewards
    generalising to unseen scenes, as val measures; it falls back to episodes with < 2 scenes."""
    if len(episodes) < 2:
        raise Ask4HelpError(f"need at least 2 episodes (train + holdout), got {len(episodes)}")
    rng = np.random.default_rng(seed)
    scenes = sorted({e.scene_id for e in episodes})
    if by_scene and len(scenes) >= 2:
        held: set[str] = set()
        count = 0
        for j in rng.permutation(len(scenes)):
            if held and count >= fraction * len(episodes):
                break
            if len(held) == len(scenes) - 1:
                break
            held.add(scenes[j])
            count += sum(e.scene_id == scenes[j] for e in episodes)
        return [e for e in episodes if e.scene_id not in held], [e for e in episodes if e.scene_id in held]
    k = min(len(episodes) - 1, max(1, round(len(episodes) * fraction)))
    order = rng.permutation(len(episodes))
    return [episodes[i] for i in order[k:]], [episodes[i] for i in order[:k]]


# --------------------------------------------------------------------------- training
def _loss(model: SuccessPredictor, episodes: Sequence[EpisodeBeliefs], pos_weight: torch.Tensor | None):
    x, lengths, labels = pad_episodes(episodes)
    logits = model(x, lengths)
    mask = _mask(lengths, x.shape[1])
    target = labels[:, None].expand_as(logits)
    per_step = F.binary_cross_entropy_with_logits(logits, target, reduction="none", pos_weight=pos_weight)
    return (per_step * mask).sum(), mask.sum()


def fit_success_predictor(
    train: Sequence[EpisodeBeliefs],
    holdout: Sequence[EpisodeBeliefs],
    cfg: SuccessPredictorConfig = SuccessPredictorConfig(),
    log: Callable[[str], None] | None = None,
) -> tuple[SuccessPredictor, dict]:
    """Train on ``train`` (per-step BCE, Adam); keep the epoch with the lowest holdout BCE; stop
    after ``cfg.patience`` epochs without improvement. Returns the (unfrozen) best model and a
    history ``{"epochs": [...], "best_epoch", "updates", "pos_weight"}``."""
    if not train or not holdout:
        raise Ask4HelpError("success predictor training needs train and holdout episodes")
    belief_size = train[0].beliefs.shape[1]
    rng = np.random.default_rng(cfg.seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = SuccessPredictor(belief_size, cfg)
    pos_weight = None
    if cfg.balance_classes:
        pos = sum(e.length for e in train if e.success)
        neg = sum(e.length for e in train if not e.success)
        pos_weight = torch.tensor(neg / pos if pos and neg else 1.0)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    best_loss, best_state, best_epoch, bad, updates = math.inf, None, -1, 0, 0
    history = []
    for epoch in range(cfg.epochs):
        model.train()
        order = rng.permutation(len(train))
        total, steps = 0.0, 0.0
        for a in range(0, len(order), cfg.batch_size):
            batch = [train[i] for i in order[a : a + cfg.batch_size]]
            loss_sum, count = _loss(model, batch, pos_weight)
            opt.zero_grad()
            (loss_sum / count).backward()
            nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            opt.step()
            updates += 1
            total, steps = total + float(loss_sum.detach()), steps + float(count)
        model.eval()
        with torch.no_grad():
            h_sum, h_count = 0.0, 0.0
            for a in range(0, len(holdout), 256):
                s, c = _loss(model, holdout[a : a + 256], pos_weight)
                h_sum, h_count = h_sum + float(s), h_count + float(c)
        holdout_loss = h_sum / h_count
        history.append({"epoch": epoch, "train_bce": total / steps, "holdout_bce": holdout_loss})
        if log:
            log(f"epoch {epoch:3d}  train bce {total / steps:.4f}  holdout bce {holdout_loss:.4f}")
        if holdout_loss < best_loss - 1e-6:
            best_loss, best_epoch, bad = holdout_loss, epoch, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            bad += 1
            if bad >= cfg.patience:
                break
    if best_state is not None:  # None only if every holdout loss was NaN: keep the last epoch
        model.load_state_dict(best_state)
    model.eval()
    return model, {
        "epochs": history,
        "best_epoch": best_epoch,
        "updates": updates,
        "pos_weight": None if pos_weight is None else float(pos_weight),
    }


@torch.no_grad()
def predict_episodes(
    model: SuccessPredictor, episodes: Sequence[EpisodeBeliefs], batch: int = 256
) -> list[np.ndarray]:
    """Per episode, the probability of success at each of its steps (from its start)."""
    model.eval()
    out = []
    for a in range(0, len(episodes), batch):
        chunk = episodes[a : a + batch]
        x, lengths, _ = pad_episodes(chunk)
        probs = torch.sigmoid(model(x, lengths)).numpy()
        out += [probs[i, : e.length].astype(np.float64) for i, e in enumerate(chunk)]
    return out


# --------------------------------------------------------------------------- files
@dataclass(frozen=True)
class PredictorRecord:
    """What a success predictor's file records of how it was made: the frozen agent it reads (its
    weights checksum) and that agent's file, the measured metrics, the optimiser steps and the
    command line (None: this process's)."""

    agent: FrozenAgent | None = None
    agent_path: str | Path | None = None
    metrics: dict | None = None
    steps: int | None = None
    command: str | None = None


def save_success_predictor(
    path: str | Path,
    model: SuccessPredictor,
    task: str,
    cfg: SuccessPredictorConfig,
    record: PredictorRecord = PredictorRecord(),
) -> dict:
    """Write the predictor (kind ``success-predictor``) with its model config, the agent it reads
    (weights checksum and path), its training config and its measured metrics."""
    agent, agent_path, metrics, steps, command = (
        record.agent,
        record.agent_path,
        record.metrics,
        record.steps,
        record.command,
    )
    extra = {
        "train_config": to_dict(cfg),
        "train_split": TRAIN_SPLIT,
        "eval_split": EVAL_SPLIT,
        "agent_checksum": None if agent is None else weights_checksum(agent),
        "agent_path": None if agent_path is None else record_path(agent_path),
        "metrics": _json_safe(metrics or {}),
    }
    return save_checkpoint(
        path,
        model.state_dict(),
        {
            "kind": SUCCESS_PREDICTOR_KIND,
            "task": task,
            "model_config": model.model_config(),
            "steps": steps,
            "command": command or " ".join(sys.argv),
            "extra": extra,
        },
    )


def load_success_predictor(
    path: str | Path, task: str, belief_size: int, agent: FrozenAgent | None = None
) -> SuccessPredictor:
    """A frozen (eval, no gradients) predictor from ``path``. One-line CheckpointError when the
    file is not a success predictor for ``task``, reads another belief size, or (with ``agent``)
    was trained on a different agent's beliefs."""
    state, meta = load_checkpoint(path, expect_kind=SUCCESS_PREDICTOR_KIND, expect_task=task)
    mc = dict(meta.get("model_config") or {})
    found = mc.pop("belief_size", None)
    if found != int(belief_size):
        raise CheckpointError(
            f"success predictor {path} reads beliefs of size {found}, the agent's beliefs have size {belief_size}"
        )
    if agent is not None:
        want = (meta.get("extra") or {}).get("agent_checksum")
        if want is not None and want != weights_checksum(agent):
            raise CheckpointError(
                f"success predictor {path} was trained on another agent's beliefs "
                f"(agent weights checksum {want[:12]}... differs)"
            )
    cfg = from_dict(
        SuccessPredictorConfig,
        {k: v for k, v in mc.items() if k in MODEL_FIELDS},
        f"success predictor {path}",
        CheckpointError,
        "model_config",
    )
    try:
        model = SuccessPredictor(int(belief_size), cfg)
        model.load_state_dict(state)
    except (RuntimeError, ValueError, TypeError) as e:
        first = str(e).strip().splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit the success predictor ({first})") from None
    return freeze(model)


def _json_safe(obj):
    """NaN (an AUC with one class absent) -> None, so the metadata stays strict JSON."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


__all__ = [
    "SUCCESS_PREDICTOR_KIND",
    "EpisodeBeliefs",
    "PredictorRecord",
    "SuccessPredictor",
    "collect_episodes",
    "fit_success_predictor",
    "load_success_predictor",
    "pad_episodes",
    "predict_episodes",
    "save_success_predictor",
    "split_holdout",
]
