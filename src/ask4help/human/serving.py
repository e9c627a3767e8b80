"""What ``ask4help human serve`` deploys and says when it starts: the deployment rule (the default
``--target-success 0.9`` when no rule is given) and the start banner (the address, the rule, who
may play and, for tokens made at start, each participant's link)."""

from __future__ import annotations

import socket

from ask4help.evaluation.deploy import DeploymentRule
from ask4help.evaluation.selection import DEFAULT_CONFIDENCE  # of the bounds (ask4help evaluate's default too)
from ask4help.human.access import Participants, is_loopback

DEFAULT_TARGET_SUCCESS = 0.9  # the rule of a study page when none of the three is given


def deployment_rule(
    reward_config: int | None,
    max_help: float | None,
    target_success: float | None,
    confidence: float | None,
    max_help_rule: str = "bound",
) -> DeploymentRule:
    """The rule of the flags given, or :data:`DEFAULT_TARGET_SUCCESS` at :data:`DEFAULT_CONFIDENCE`
    (or ``confidence``) when none of the three is given; ``max_help_rule``: how ``--max-help`` picks."""
    default = reward_config is None and max_help is None and target_success is None
    if default:
        target_success = DEFAULT_TARGET_SUCCESS
    if target_success is not None and confidence is None:
        confidence = DEFAULT_CONFIDENCE
    return DeploymentRule(reward_config, max_help, target_success, confidence, default, max_help_rule)


def base_url(host: str, port: int) -> str:
    """The page's address as a participant types it (an unspecified address: this machine's name)."""
    shown = socket.gethostname() if host in ("0.0.0.0", "::", "") else host
    return f"http://[{shown}]:{port}" if ":" in shown else f"http://{shown}:{port}"


def banner(
    url: str,
    host: str,
    rule: DeploymentRule,
    reward_config: int,
    episodes: str,
    db: str,
    participants: Participants | None,
    picked: str = "",
) -> list[str]:
    """The lines ``human serve`` prints at start (links with tokens only for tokens made at start);
    ``picked``: what the rule's calibrated pick is and its bound (``load_ask4help``'s ``deployment``)."""
    lines = [
        f"serving {url}  ({episodes} episodes per participant; trials in {db}; Ctrl+C stops)",
        f"deployment rule: {rule.describe()}: reward configuration {reward_config}",
    ]
    if picked:
        lines.append(f"  {picked}")
    if participants is None:
        lines.append("access: anyone who can reach the page, with any participant id (loopback, no --participants)")
        return lines
    if participants.source is None:
        lines.append(
            f"access: {len(participants.entries)} participants, each by their own link (tokens made for "
            "this run: they stop working when the server stops; for lasting links give "
            "--participants FILE):"
        )
        lines += [f"  {name}  {link}" for name, link in participants.links(url)]
    else:
        lines.append(
            f"access: the {len(participants.entries)} participants of {participants.source} "
            f"({', '.join(participants.names)}), each by their own link {url}/#token=TOKEN"
        )
    if not is_loopback(host):
        lines.append(
            "tokens over plain HTTP are only as private as the network: beyond a trusted network, serve "
            "behind a TLS-terminating proxy"
        )
    return lines


__all__ = ["DEFAULT_CONFIDENCE", "DEFAULT_TARGET_SUCCESS", "banner", "base_url", "deployment_rule"]
