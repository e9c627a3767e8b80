"""Who may play and read trials on a ``human serve`` page: the participants and their tokens.

On a loopback address (127.0.0.1, ::1, localhost) with no ``--participants`` anyone who can reach
the port is on this machine, so a participant types an id and plays, as before. Beyond loopback
(or whenever ``--participants FILE`` is given) each participant has a secret token and opens their
own link, ``http://HOST:PORT/#token=TOKEN``: the fragment after ``#`` never leaves the browser in
a request line, the page sends it in its WebSocket ``join`` message, and the trial pages are read
with ``/trials?token=TOKEN``. A token gives its participant's own session and trials only; it is
compared in constant time (:func:`hmac.compare_digest`) and never written to the trials DB or a
log. Over plain HTTP a token is only as private as the network it crosses: beyond a trusted
network put a TLS-terminating proxy in front.

The participants file is UTF-8 text, one participant a line: ``NAME TOKEN`` separated by spaces or
tabs; blank lines and lines starting with ``#`` are ignored. NAME is a participant id (1-32
letters, digits, ``_`` or ``-``); TOKEN is 16-128 letters, digits, ``_`` or ``-`` (what
``python -c "import secrets; print(secrets.token_urlsafe(24))"`` prints). Names and tokens are
unique.
"""

from __future__ import annotations

import hmac
import ipaddress
import re
import secrets
from dataclasses import dataclass, replace
from pathlib import Path

from ask4help.errors import Ask4HelpError
from ask4help.human.protocol import PARTICIPANT_PATTERN, TOKEN_PATTERN

TOKEN_BYTES = 24  # secrets.token_urlsafe(24): 32 characters, 192 random bits
NEW_PARTICIPANTS = 8  # participants made when tokens are needed and no file gives them
LOOPBACK_NAMES = ("localhost",)

_NAME = re.compile(PARTICIPANT_PATTERN)
_TOKEN = re.compile(TOKEN_PATTERN)
_FORMAT = "expected 'NAME TOKEN' (an id of 1-32 letters, digits, '_' or '-', then a token of 16-128 of them)"


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1, localhost)."""
    host = host.strip().strip("[]").lower()
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Participants:
    """The study's participants, ``(name, token)`` pairs; ``source``: the file, or None if made here."""

    entries: tuple[tuple[str, str], ...]
    source: str | None = None

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.entries)

    def who(self, token: str | None) -> str | None:
        """The participant whose token this is, or None. Every token is compared, in constant time."""
        if not token:
            return None
        given = token.encode("utf-8")
        found = None
        for name, known in self.entries:
            if hmac.compare_digest(given, known.encode("utf-8")):
                found = name
        return found

    def links(self, base_url: str) -> list[tuple[str, str]]:
        """``(name, link)`` per participant: the page with the token in its fragment."""
        return [(name, f"{base_url.rstrip('/')}/#token={token}") for name, token in self.entries]


def new_participants(n: int = NEW_PARTICIPANTS) -> Participants:
    """``p1``..``pN``, each with a fresh token from :mod:`secrets` (valid until the server stops)."""
    if n < 1:
        raise Ask4HelpError(f"--new-participants {n}: expected at least 1")
    return Participants(tuple((f"p{i + 1}", secrets.token_urlsafe(TOKEN_BYTES)) for i in range(n)))


def parse_participants(text: str, label: str = "--participants") -> Participants:
    """The participants of a participants file's text (see the module's docstring), or one
    :class:`Ask4HelpError` line (starting with ``label``) naming the line and what was expected.
    Errors never quote a token."""
    source = label
    entries: list[tuple[str, str]] = []
    names: dict[str, int] = {}
    tokens: dict[str, int] = {}
    for i, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 2:
            raise Ask4HelpError(f"{source} line {i}: {len(fields)} fields; {_FORMAT}")
        name, token = fields
        if not _NAME.match(name):
            shown = name if len(name) <= 40 else name[:40] + "..."
            raise Ask4HelpError(f"{source} line {i}: participant id {shown!r}; {_FORMAT}")
        if not _TOKEN.match(token):
            raise Ask4HelpError(
                f"{source} line {i}: the token of {name} is not 16-128 letters, digits, '_' or '-' "
                f"(it has {len(token)} characters)"
            )
        if name in names:
            raise Ask4HelpError(f"{source} line {i}: participant {name} is already on line {names[name]}")
        if token in tokens:
            raise Ask4HelpError(
                f"{source} line {i}: {name} has the same token as line {tokens[token]}; "
                "each participant needs their own"
            )
        names[name], tokens[token] = i, i
        entries.append((name, token))
    if not entries:
        raise Ask4HelpError(f"{source}: no participants; {_FORMAT}, one a line")
    return Participants(tuple(entries))


def read_participants(path: Path) -> Participants:
    source = f"--participants {path}"
    if not path.is_file():
        raise Ask4HelpError(f"{source}: no such file; expected a participants file ('NAME TOKEN' lines)")
    try:
        text = path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise Ask4HelpError(f"{source}: cannot be read as UTF-8 text ({type(e).__name__})") from None
    return replace(parse_participants(text, source), source=str(path))


def study_access(host: str, participants_file: Path | None, new: int | None) -> Participants | None:
    """Who may play: None (anyone with an id: loopback, no file, no ``--new-participants``), the
    file's participants, or ``new`` (default :data:`NEW_PARTICIPANTS`) fresh ones."""
    if participants_file is not None and new is not None:
        raise Ask4HelpError("give one of --participants and --new-participants, not both")
    if participants_file is not None:
        return read_participants(participants_file)
    if new is None and is_loopback(host):
        return None
    return new_participants(NEW_PARTICIPANTS if new is None else new)


__all__ = [
    "NEW_PARTICIPANTS",
    "Participants",
    "is_loopback",
    "new_participants",
    "parse_participants",
    "read_participants",
    "study_access",
]
