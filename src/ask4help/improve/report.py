"""The report of an ``ask4help improve`` run: ``rounds.json``, ``report.md`` and ``help_over_rounds.png``.

``rounds.json`` is a list with one object per finished round (round 0 first):

* ``round``; ``agent``, ``policy``, ``calibration``: the round's files, as paths under the run
  directory as it was given (repo-relative when ``--out`` is);
* ``agent_success_val``, ``agent_success_test``: the agent alone;
* ``help_at_90_val`` ... ``help_at_99_test``: the least expert proportion of a calibrated operating
  point reaching that success on the split (None: none reaches it);
* ``oracle_help_at_90_test`` ...: the hindsight takeover oracle's, for the round's agent (None where
  it was not traced: ``oracle_measured`` false);
* ``labels``: expert labels (steps where the expert acted) in the deployment data so far;
* ``pick``, ``pick_success_test``, ``pick_help_test``, ``target_met_test``: the operating point the
  deployment rule picks on the round's calibration, measured on test, and whether it met the rule;
* ``deploy_success``, ``deploy_help``: the round's own deployment (round 0: none), on its training
  episodes; ``deploy_drift``: the drift alarm over it against the promise of the calibration it
  deployed (:func:`ask4help.evaluation.drift.drift_report`; None for Naive Helper or human trials);
  ``seconds``: each phase's wall time.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ask4help.config import ImproveConfig  # noqa: E402
from ask4help.improve import phases  # noqa: E402
from ask4help.improve.dataset import round_outcomes  # noqa: E402
from ask4help.improve.phases import RoundFiles, write_json  # noqa: E402
from ask4help.outputs import write_bytes_atomic, write_text_atomic  # noqa: E402

_NONE = {"agent_success": None, "help_at": {}, "pick": {"success": None, "expert_proportion": None}}  # no test split


def _key(level: float) -> str:
    return f"{round(100 * level):d}"


def round_row(out: Path, r: int, cfg: ImproveConfig, labels: int) -> dict:
    """rounds.json's object for the finished round ``r``."""
    files = RoundFiles(out, r)
    measured = json.loads(files.measure.read_text())
    done = json.loads(files.done.read_text())
    val, test = measured["val"], measured.get("test") or _NONE
    row = {
        "round": r,
        "agent": str(files.agent),
        "policy": str(files.policy),
        "calibration": str(files.calibration),
        "agent_success_val": val["agent_success"],
        "agent_success_test": test["agent_success"],
    }
    for split, m in (("val", val), ("test", test)):
        for level in cfg.levels:
            row[f"help_at_{_key(level)}_{split}"] = m["help_at"].get(f"{level:g}")
    row["oracle_measured"] = "oracle_help_at" in test
    for level in cfg.levels:
        row[f"oracle_help_at_{_key(level)}_test"] = (test.get("oracle_help_at") or {}).get(f"{level:g}")
    pick = test["pick"]
    met = None if pick["success"] is None else phases.target_met(cfg, pick)
    row.update(
        labels=labels,
        pick=measured["pick"],
        pick_success_test=pick["success"],
        pick_help_test=pick["expert_proportion"],
        target_met_test=met,
        deploy_drift=done.get("deploy_drift"),
        seconds=done.get("seconds", {}),
    )
    return row


def _deployment(out: Path, r: int, task: str | None) -> tuple[int, float | None, float | None]:
    """Round ``r``'s expert labels, deployment success and help (0, None, None for round 0)."""
    if r == 0:
        return 0, None, None
    episodes = round_outcomes(RoundFiles(out, r).data, task)
    steps = sum(n for _, n, _ in episodes)
    labels = sum(k for _, _, k in episodes)
    return labels, sum(s for s, _, _ in episodes) / len(episodes), labels / max(steps, 1)


def collect(out: Path, cfg: ImproveConfig) -> list[dict]:
    rows, labels = [], 0
    for r in range(cfg.rounds + 1):
        if not RoundFiles(out, r).done.exists():
            break
        spent, success, help_ = _deployment(out, r, None)
        labels += spent
        row = round_row(out, r, cfg, labels)
        row.update(deploy_success=success, deploy_help=help_)
        rows.append(row)
    return rows


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}%"


def _help(v) -> str:
    """A help level: ``never`` where no operating point reaches the success level."""
    return "never" if v is None else f"{100 * v:.1f}%"


def _rounds_done(rows: list[dict], cfg: ImproveConfig) -> str:
    """A finished run's "3 rounds", or "rounds 0-1 (of 3)" where it stopped (or is still running)."""
    last = rows[-1]["round"]
    return f"{cfg.rounds} rounds" if last >= cfg.rounds else f"rounds 0-{last} (of {cfg.rounds})"


def report_markdown(rows: list[dict], cfg: ImproveConfig) -> str:
    rule = (
        f"--target-success {cfg.target_success:g}"
        if cfg.target_success is not None
        else f"--max-help {cfg.max_help:g}"
    )
    levels = [_key(level) for level in cfg.levels]
    lines = [
        "# ask4help improve",
        "",
        f"{_rounds_done(rows, cfg)} of {cfg.episodes_per_round} {cfg.deploy_split} episodes, deployed at {rule} "
        f"(confidence {cfg.confidence:g}), asker: {cfg.asker}, re-fitted for {cfg.asker_steps:,} PPO frames "
        f"({cfg.asker_init}, {'overlapped' if cfg.asker_overlap else 'not overlapped'}"
        f"{f', the best of {cfg.asker_candidates} on calib' if cfg.asker_candidates > 1 else ''}). Help: the least "
        "expert proportion of a calibrated operating point that reaches the success level on the split.",
        "",
    ]
    head = ["round", "agent alone val", "agent alone test"]
    head += [f"help @{lv}% val" for lv in levels] + [f"help @{lv}% test" for lv in levels]
    head += [f"oracle @{lv}% test" for lv in levels] + [
        "labels",
        "pick",
        "pick test success / help",
        "target met (test)",
    ]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["round"]), _pct(r["agent_success_val"]), _pct(r["agent_success_test"])]
        cells += [_help(r[f"help_at_{lv}_val"]) for lv in levels] + [_help(r[f"help_at_{lv}_test"]) for lv in levels]
        oracle = _help if r.get("oracle_measured") else _pct  # n/a where the oracle was not traced
        cells += [oracle(r[f"oracle_help_at_{lv}_test"]) for lv in levels]
        cells += [f"{r['labels']:,}", str(r["pick"]), f"{_pct(r['pick_success_test'])} / {_pct(r['pick_help_test'])}"]
        cells.append({True: "yes", False: "no", None: "n/a"}[r["target_met_test"]])
        lines.append("| " + " | ".join(cells) + " |")
    drift = [(r["round"], r["deploy_drift"]) for r in rows if r.get("deploy_drift")]
    if drift:
        from ask4help.evaluation.drift import describe_drift

        lines += [
            "",
            "The drift alarm over each round's deployment (its training episodes), against the promise of the",
        ]
        lines += ["calibration it deployed:", ""]
        lines += [f"- round {r}: {describe_drift(d)}" for r, d in drift]
    lines += ["", "Wall time per phase (s):", ""]
    phases = ("deploy", "finetune", "refit", "calibrate", "measure")
    lines += ["| round | " + " | ".join(phases) + " |", "|---|" + "---|" * len(phases)]
    for r in rows:
        lines.append(f"| {r['round']} | " + " | ".join(str(r["seconds"].get(p, "")) for p in phases) + " |")
    return "\n".join(lines) + "\n"


def plot_rounds(rows: list[dict], cfg: ImproveConfig) -> bytes:
    """help_over_rounds.png: the help each success level needs on test per round (solid), the oracle's
    for the round's agent (dotted), and the agent alone's success (right axis)."""
    fig, ax = plt.subplots(figsize=(7, 5))
    x = [r["round"] for r in rows]
    for level, color in zip(cfg.levels, ("tab:blue", "tab:orange", "tab:green", "tab:red")):
        k = _key(level)
        ys = [None if r[f"help_at_{k}_test"] is None else 100 * r[f"help_at_{k}_test"] for r in rows]
        oy = [None if r[f"oracle_help_at_{k}_test"] is None else 100 * r[f"oracle_help_at_{k}_test"] for r in rows]
        ax.plot(x, [float("nan") if y is None else y for y in ys], "o-", color=color, label=f"Ask4Help @ {k}% success")
        ax.plot(x, [float("nan") if y is None else y for y in oy], ":", color=color, label=f"oracle @ {k}%")
    frozen = rows[0].get("oracle_help_at_95_test") if 0.95 in cfg.levels else None
    if frozen is not None:  # no method that keeps the agent frozen needs less than its oracle
        ax.axhline(100 * frozen, color="grey", ls="-.", lw=1, label="frozen agent's oracle @ 95% (round 0)")
    ax.set_xlabel("round")
    ax.set_ylabel("expert proportion needed on test (%)")
    ax.set_xticks(x)
    right = ax.twinx()
    alone = [float("nan") if r["agent_success_test"] is None else 100 * r["agent_success_test"] for r in rows]
    right.plot(x, alone, "ks--", label="agent alone: success (test)")
    right.set_ylabel("agent alone success on test (%)")
    handles = ax.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    ax.grid(alpha=0.3)
    fig.legend(handles=handles, fontsize=7, loc="lower center", ncol=3, frameon=False)
    fig.tight_layout(rect=(0, 0.17, 1, 1))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_report(out: Path, cfg: ImproveConfig) -> list[dict]:
    rows = collect(out, cfg)
    write_json(out / "rounds.json", rows)
    write_text_atomic(out / "report.md", report_markdown(rows, cfg))
    write_bytes_atomic(out / "help_over_rounds.png", plot_rounds(rows, cfg))
    return rows


__all__ = ["collect", "plot_rounds", "report_markdown", "round_row", "write_report"]
