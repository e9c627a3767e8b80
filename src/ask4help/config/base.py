"""The value types every config uses (ranges checked with pydantic wherever a config is read from a
file: checkpoint metadata, a run's config.json) and the config helpers."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Annotated, Any, TypeVar

from pydantic import Field

from ask4help.errors import Ask4HelpError

T = TypeVar("T")

PosInt = Annotated[int, Field(gt=0)]
NonNegInt = Annotated[int, Field(ge=0)]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]  # numpy, torch and gymnasium all accept it
Finite = Annotated[float, Field(allow_inf_nan=False)]
PosFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(
    cls: type[T], data: Any, where: str = "config", error: type[Exception] = Ask4HelpError, field: str = ""
) -> T:
    """Rebuild a (nested) config dataclass from ``to_dict`` output (e.g. read from a file), every
    field checked against its type and range; unknown keys are an error. A one-line ``error``
    naming ``where`` and the field (under ``field``, where ``data`` sits in its file) otherwise."""
    from ask4help.validation import parse

    return parse(cls, data, where, error, field)


def config_hash(cfg: Any) -> str:
    """Short stable hash of a config, used to tag cached tables and versioned episode files."""
    blob = json.dumps(to_dict(cfg), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:12]
