import copy
import os
import sysconfig

import pytest
import yaml

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIGS = os.path.join(ROOT, "configs")
SCENARIOS = os.path.join(CONFIGS, "scenarios")
PAIRS = ("paper-viscous", "mr-servo", "friction-plate")


def console_script(name: str) -> str:
    """The path of an installed console script in this interpreter's own scripts folder: a test must not
    depend on the venv's bin being on PATH (CI and a new user do not put it there)."""
    path = os.path.join(sysconfig.get_path("scripts"), name)
    assert os.path.exists(path), f"console script {name} not installed next to this interpreter ({path})"
    return path


def config_path(name: str) -> str:
    return os.path.join(CONFIGS, f"{name}.yaml")


def scenario_path(name: str) -> str:
    return os.path.join(SCENARIOS, f"{name}.yaml")


def raw_config(name: str = "paper-viscous") -> dict:
    with open(config_path(name), encoding="utf-8") as fh:
        return yaml.safe_load(fh)


def edited(name: str = "paper-viscous", **sections) -> dict:
    """A shipped config with some sections' keys replaced (dotted keys allowed: friction='viscous.motor')."""
    data = copy.deepcopy(raw_config(name))
    for sec, changes in sections.items():
        for key, value in changes.items():
            node = data.setdefault(sec, {})
            parts = key.split(".")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = value
    return data


@pytest.fixture
def tmp_yaml(tmp_path):
    def write(data, name="cfg.yaml"):
        path = tmp_path / name
        path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data, encoding="utf-8")
        return str(path)

    return write
