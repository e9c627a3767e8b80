"""The messages a page may send over the WebSocket, checked before anything acts on them.

Everything from a page is untrusted: a message is text JSON of at most :data:`MAX_MESSAGE`
characters, one of the types below with exactly their fields (``extra="forbid"``); anything else
gets a one-line ``error`` reply and changes nothing.

* ``{"type": "join", "participant": ID, "token": TOKEN}``: first message; ID is 1-32 of
  ``A-Z a-z 0-9 _ -``, TOKEN 16-128 of them. A server with participants' tokens (``access.py``)
  needs the token (the ID, if given, must be the token's participant); an open one needs the ID.
  The reply ``joined`` carries the connection's ``session`` id, fresh at each join.
* ``{"type": "start", "session": S}``: start the participant's next episode.
* ``{"type": "key", "key": K, "trial": N, "t": T, "client_ms": MS, "session": S}``: the answer to the
  help request of step T of trial N (``client_ms``: the page's own time from the border to the key,
  optional).

``start`` and ``key`` name the session they belong to: a message of a closed session (an earlier
connection of the same participant, replayed) is refused, even for a help request shown again.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

MAX_MESSAGE = 1024  # characters; uvicorn itself drops a connection sending more than 64 KiB in one message
PARTICIPANT_PATTERN = r"^[A-Za-z0-9_-]{1,32}$"
TOKEN_PATTERN = r"^[A-Za-z0-9_-]{16,128}$"
SESSION_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Join(_Message):
    type: Literal["join"]
    participant: Annotated[str, Field(pattern=PARTICIPANT_PATTERN)] | None = None
    token: Annotated[str, Field(pattern=TOKEN_PATTERN)] | None = None


class Start(_Message):
    type: Literal["start"]
    session: Annotated[str, Field(pattern=SESSION_PATTERN)]


class Key(_Message):
    type: Literal["key"]
    key: Annotated[str, Field(min_length=1, max_length=16)]
    trial: Annotated[int, Field(ge=0)]
    t: Annotated[int, Field(ge=0)]
    client_ms: Annotated[float, Field(ge=0, le=3_600_000, allow_inf_nan=False)] | None = None
    session: Annotated[str, Field(pattern=SESSION_PATTERN)]


Message = Annotated[Join | Start | Key, Field(discriminator="type")]
_ADAPTER = TypeAdapter(Message)


class Refused(Exception):
    """A message refused; ``code`` names why (the page shows ``message``)."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message

    def reply(self) -> dict:
        return {"type": "error", "code": self.code, "message": self.message}


def parse_message(raw: dict) -> Join | Start | Key:
    """An ASGI ``websocket.receive`` event as a checked message, or :class:`Refused`."""
    text = raw.get("text")
    if text is None:
        raise Refused("binary", "binary messages are not accepted; send JSON text")
    if len(text) > MAX_MESSAGE:
        raise Refused("too_large", f"message of {len(text)} characters; at most {MAX_MESSAGE}")
    try:
        return _ADAPTER.validate_json(text)
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "message"
        if first.get("type") == "json_invalid":
            raise Refused("malformed", "not valid JSON") from None
        if where.startswith("join.participant"):
            raise Refused("bad_participant", "a participant id is 1 to 32 letters, digits, '_' or '-'") from None
        if where.startswith("join.token"):
            raise Refused("bad_token", "not a valid token: open your own link again") from None
        raise Refused("malformed", f"{where}: {first.get('msg', 'invalid')}"[:200]) from None


__all__ = [
    "MAX_MESSAGE",
    "PARTICIPANT_PATTERN",
    "SESSION_PATTERN",
    "TOKEN_PATTERN",
    "Join",
    "Key",
    "Refused",
    "Start",
    "parse_message",
]
