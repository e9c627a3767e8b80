"""Ask4Help against every baseline a sweep measured.

A baseline is any measured helper row that is neither Ask4Help nor the oracle: Naive Helper and
Model Confusion (and any other helper) of the ``points`` table, the agent alone and the expert
alone, the M x N heuristic (``mn`` table) and the budget table's non-Ask4Help rows (Model
Confusion under the expert budget). Each belongs to a *family* named for people ("M x N",
"Model Confusion (budget)"); at a success level the best baseline is the family point that
reaches it with the least expert proportion. The report's findings, its table of help needed and
its plots all read the baselines from :func:`baseline_rows`, so none measured is left out.
"""

from __future__ import annotations

from dataclasses import dataclass

NAMES = {"nh": "Naive Helper", "mc": "Model Confusion", "mn": "M x N", "none": "agent alone", "expert": "expert alone"}
REFERENCES = ("agent alone", "expert alone")  # one-row baselines: in the best-baseline choice, not counted as curves
_NOT_BASELINES = ("ask4help", "oracle")


def _is_ours(method: str) -> bool:
    return any(method == m or method.startswith(m + " ") or method.startswith(m + "@") for m in _NOT_BASELINES)


def baseline_rows(results: dict) -> list[dict]:
    """Every measured non-oracle baseline row, each a copy with ``family`` (its name for people)."""
    rows = []
    for table, suffix in (("points", ""), ("mn", ""), ("budget", " (budget)")):
        for r in results.get(table, []):
            if _is_ours(r["method"]) or "expert_proportion" not in r or "success" not in r:
                continue
            rows.append({**r, "family": NAMES.get(r["method"], r["method"]) + suffix})
    return rows


def families(rows: list[dict]) -> list[str]:
    """The baseline families of ``rows``, in order of first appearance, the agent and expert alone last."""
    found = list(dict.fromkeys(r["family"] for r in rows))
    return [f for f in found if f not in REFERENCES] + [f for f in found if f in REFERENCES]


def least_help(rows: list[dict], success: float) -> dict | None:
    """The row reaching ``success`` with the least expert proportion (ties: the higher success)."""
    ok = [r for r in rows if r["success"] >= success]
    return min(ok, key=lambda r: (r["expert_proportion"], -r["success"])) if ok else None


def frontier(rows: list[dict], metric: str = "success") -> list[dict]:
    """The rows no other row beats (no more help and a higher ``metric``, or less help and at least
    as high), sorted by expert proportion."""

    def beaten(r):
        return any(
            (o["expert_proportion"] <= r["expert_proportion"] and o[metric] > r[metric])
            or (o["expert_proportion"] < r["expert_proportion"] and o[metric] >= r[metric])
            for o in rows
        )

    return sorted((r for r in rows if not beaten(r)), key=lambda r: r["expert_proportion"])


@dataclass(frozen=True)
class LevelComparison:
    """Ask4Help and the best baseline at one success level."""

    level: float
    ours: dict | None  # Ask4Help's least-help point reaching the level (None: never)
    best: dict | None  # the best baseline's point (None: no baseline reaches it)
    per_family: dict[str, dict | None]  # each family's least-help point reaching the level

    @property
    def ratio(self) -> float | None:
        """Ask4Help's help over the best baseline's (None where either never reaches it or the best
        needs no help)."""
        if self.ours is None or self.best is None or self.best["expert_proportion"] <= 0:
            return None
        return self.ours["expert_proportion"] / self.best["expert_proportion"]

    @property
    def baseline_wins(self) -> bool:
        """Whether the best baseline reaches the level with less help than Ask4Help (or Ask4Help never does)."""
        if self.best is None:
            return False
        return self.ours is None or self.best["expert_proportion"] < self.ours["expert_proportion"]


def compare(ours: list[dict], baselines: list[dict], level: float) -> LevelComparison:
    per_family = {f: least_help([b for b in baselines if b["family"] == f], level) for f in families(baselines)}
    return LevelComparison(level, least_help(ours, level), least_help(baselines, level), per_family)


def _ep(row: dict | None) -> str:
    return "never" if row is None else f"{100 * row['expert_proportion']:.1f}%"


def point_name(row: dict) -> str:
    """``M x N 40x40``, ``Naive Helper p=0.2``, ``agent alone``: a baseline point for people."""
    param, family = row.get("param"), row["family"]
    if param is None or family in REFERENCES:
        return family
    key = {"Naive Helper": "p=", "Model Confusion": "eps=", "Model Confusion (budget)": "eps="}.get(family, "")
    return f"{family} {key}{param}"


def level_finding(c: LevelComparison) -> str:
    """One line: Ask4Help's help at the level, the best baseline and the ratio, every family's help."""
    head = f"{c.level:.0%} success: " + (
        "Ask4Help never reaches it (in this sweep)"
        if c.ours is None
        else f"Ask4Help needs {_ep(c.ours)} expert proportion"
    )
    if c.best is None:
        line = head + "; no baseline reaches it"
    else:
        name, fam = point_name(c.best), c.best["family"]
        line = head + f"; the best baseline is {name} at {_ep(c.best)}"
        if c.ours is None:
            line += f": {fam} beats Ask4Help here"
        elif c.best["expert_proportion"] <= 0:
            line += (
                f": {fam} reaches it without help and beats Ask4Help here" if c.baseline_wins else ", as Ask4Help does"
            )
        else:
            verdict = (
                f"{fam} beats Ask4Help here"
                if c.baseline_wins
                else ("Ask4Help needs less" if c.ratio < 1 else "a tie")
            )
            line += f" (Ask4Help / best baseline = {c.ratio:.2f}x: {verdict})"
    others = [f"{f} {_ep(r)}" for f, r in c.per_family.items()]
    return line + (" [every baseline: " + ", ".join(others) + "]" if others else "") + "."


def beaten_summary(comparisons: list[LevelComparison]) -> str | None:
    """One plain line naming the success levels where a baseline beats Ask4Help, and which (None: nowhere)."""
    lost = [c for c in comparisons if c.baseline_wins]
    if not lost:
        return None
    by = ", ".join(f"{c.level:.0%} ({point_name(c.best)})" for c in lost)
    return (
        f"A baseline beats Ask4Help (reaches the success level with less help) at {len(lost)} of "
        f"{len(comparisons)} success levels: {by}."
    )


def dominance_findings(ours: list[dict], baselines: list[dict]) -> list[str]:
    """Per baseline family with a curve (not the agent or expert alone): how many of its points an
    Ask4Help point matches (no more help, at least the success), and which it does not."""
    out = []
    if not ours:
        return out
    for fam in families(baselines):
        if fam in REFERENCES:
            continue
        base = [b for b in baselines if b["family"] == fam]
        rest = [
            b
            for b in base
            if not any(a["expert_proportion"] <= b["expert_proportion"] and a["success"] >= b["success"] for a in ours)
        ]
        line = (
            f"{len(base) - len(rest)} of {len(base)} {fam} points have an Ask4Help point with no more help and "
            "at least their success"
        )
        if rest:
            line += "; not: " + ", ".join(
                f"{point_name(b)} ({100 * b['expert_proportion']:.1f}% EP, {100 * b['success']:.1f}%)" for b in rest
            )
        out.append(line + ".")
    return out


__all__ = [
    "LevelComparison",
    "NAMES",
    "REFERENCES",
    "baseline_rows",
    "beaten_summary",
    "compare",
    "dominance_findings",
    "families",
    "frontier",
    "least_help",
    "level_finding",
    "point_name",
]
