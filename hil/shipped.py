"""The files shipped with the package: the motor/clutch configs, the scenarios and the DBC.

In the repository they live in the top-level ``configs/`` (scenarios in ``configs/scenarios/``) and ``dbc/``.
``setup.py`` maps those two folders onto the packages ``hil.configs`` and ``hil.dbc``: a wheel carries them
under ``hil/`` (built from the same files, nothing duplicated in git), an editable install reads the
checkout's own. Everything finds them here, through importlib.resources, so the lookup is the same from any
working directory and in any install.

The rule for a ``--config`` / ``--scenario`` argument (``resolve``): an existing file wins; otherwise a bare
name (no folder part, ``.yaml`` optional) names a shipped file: ``--config mr-servo``, ``--scenario exp1``.
The DBC: an explicit path, then ``$HIL_DBC``, then the shipped ``drive.dbc`` (``hil.protocol.dbc.find_dbc``).
"""

from __future__ import annotations

import importlib.resources
import os
from pathlib import Path

from hil.errors import ConfigError, HilError, ScenarioError

# kind -> (package, folder inside it, file suffix)
_KINDS = {
    "config": ("hil.configs", "", ".yaml"),
    "scenario": ("hil.configs", "scenarios", ".yaml"),
    "dbc": ("hil.dbc", "", ".dbc"),
}
DEFAULT_CONFIG = "paper-viscous"  # the embedded default drive of `hil experiments` / `hil bench`
DEFAULT_DBC = "drive"


def shipped_dir(kind: str) -> Path:
    """The folder of the shipped files of one kind ("config", "scenario", "dbc") as a filesystem path."""
    package, sub, _ = _KINDS[kind]
    try:
        root = importlib.resources.files(package)
    except ModuleNotFoundError:
        raise HilError(f"the shipped {kind} files (package {package}) are not installed: reinstall flywheel-hil "
                       "(in a checkout: .venv/bin/pip install -e '.[test]')") from None
    folder = root.joinpath(sub) if sub else root
    if not isinstance(folder, Path):  # e.g. installed inside a zip: our loaders and firmware-sim need a file
        raise HilError(f"the shipped {kind} files are not on the filesystem ({folder}); install unzipped")
    return folder


def shipped_names(kind: str) -> list[str]:
    """The names (file stems) of the shipped files of one kind, sorted."""
    suffix = _KINDS[kind][2]
    return sorted(p.name[: -len(suffix)] for p in shipped_dir(kind).iterdir()
                  if p.is_file() and p.name.endswith(suffix))


def shipped(kind: str, name: str) -> Path:
    """The shipped file ``name`` (a stem, or a file name with its suffix) of one kind; ConfigError if none."""
    suffix = _KINDS[kind][2]
    stem = name[: -len(suffix)] if name.endswith(suffix) else name
    path = shipped_dir(kind) / (stem + suffix)
    if not stem or os.sep in stem or "/" in stem or not path.is_file():
        raise ConfigError([f"{name}: no shipped {kind} of that name (shipped: {', '.join(shipped_names(kind))})"])
    return path


def resolve(kind: str, arg: str | os.PathLike[str]) -> str:
    """The file a ``--config`` / ``--scenario`` argument means: an existing path wins, else a bare name is a
    shipped file; anything else is one ConfigError line (naming the shipped names)."""
    text = os.fspath(arg)
    error = ScenarioError if kind == "scenario" else ConfigError
    if os.path.exists(text) or os.path.dirname(text):  # a path (existing, or one with a folder: not a name)
        if not os.path.exists(text):
            raise error([f"{text}: no such {kind} file"])
        return text
    try:
        return str(shipped(kind, text))
    except ConfigError:
        raise error([f"{text}: no such {kind} file, nor a shipped {kind} of that name "
                           f"(shipped: {', '.join(shipped_names(kind))})"]) from None


def shown(path: str) -> str:
    """A path as a report shows it: a shipped file as ``configs/...`` or ``dbc/...`` (the same on every machine),
    any other as given."""
    if not path:
        return ""
    p = Path(path).resolve()
    for kind, top in (("config", "configs"), ("dbc", "dbc")):
        try:
            return f"{top}/{p.relative_to(shipped_dir(kind).resolve()).as_posix()}"
        except (ValueError, HilError):
            continue
    return str(path)
