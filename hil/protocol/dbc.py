"""Where the DBC is and how it is read: one cantools load per file and process.

Lookup order of ``find_dbc``: an explicit path, then ``$HIL_DBC``, then the shipped ``drive.dbc`` (the
repository's ``dbc/drive.dbc``, installed as package data ``hil.dbc``: see ``hil.shipped``).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import cantools

from hil.errors import HilError
from hil.protocol.errors import ProtocolError
from hil.shipped import DEFAULT_DBC, shipped

ENV_VAR = "HIL_DBC"


def find_dbc(path: str | os.PathLike[str] | None = None) -> Path:
    """The DBC file to use (see the module docstring); ProtocolError if none exists."""
    if path:
        p = Path(path)
        if not p.is_file():
            raise ProtocolError(f"{p}: no such DBC file")
        return p
    env = os.environ.get(ENV_VAR, "")
    if env:
        p = Path(env)
        if not p.is_file():
            raise ProtocolError(f"{ENV_VAR}={env}: no such DBC file")
        return p
    try:
        return shipped("dbc", DEFAULT_DBC)
    except HilError as exc:
        raise ProtocolError(f"{exc}; set {ENV_VAR} to a DBC file") from None


@functools.lru_cache(maxsize=8)
def _load(resolved: str) -> cantools.database.can.Database:
    try:
        return cantools.database.load_file(resolved, database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises ParseError, UnsupportedDatabaseFormatError, Error, ...
        text = " ".join(str(exc).split()) or type(exc).__name__
        text = text if len(text) <= 300 else text[:297] + "..."
        raise ProtocolError(f"{resolved}: not a valid DBC ({text})") from None


def load_database(path: str | os.PathLike[str] | None = None) -> cantools.database.can.Database:
    """The cantools database of ``find_dbc(path)`` (strict: overlapping signals are errors); cached."""
    return _load(str(find_dbc(path).resolve()))


def attribute(db: cantools.database.can.Database, message: Any, name: str) -> Any:
    """A message attribute of the DBC, with the definition's default; ENUM values as their strings."""
    definitions = db.dbc.attribute_definitions if db.dbc else {}
    definition = definitions.get(name)
    attrs = message.dbc.attributes if message.dbc else {}
    if name in attrs:
        value = attrs[name].value
    elif definition is not None:
        value = definition.default_value
    else:
        return None
    if definition is not None and definition.type_name == "ENUM" and isinstance(value, int):
        value = definition.choices[value]
    return value
