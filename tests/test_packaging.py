"""Packaging: the shipped configs, scenarios and DBC are package data, found by one rule from any directory."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile

import pytest

from conftest import CONFIGS, ROOT
from hil.config import load_config
from hil.errors import ConfigError, ScenarioError
from hil.scenario import load_scenario
from hil.shipped import resolve, shipped, shipped_names, shown


def test_the_shipped_files_are_the_repository_folders():
    """Fact: the package data is the repository's configs/, configs/scenarios/ and dbc/drive.dbc, all of it
    (one copy of each file; an editable install reads the checkout's own)."""
    repo = sorted(f[:-5] for f in os.listdir(CONFIGS) if f.endswith(".yaml"))
    assert shipped_names("config") == repo and "paper-viscous" in repo
    scn = sorted(f[:-5] for f in os.listdir(os.path.join(CONFIGS, "scenarios")) if f.endswith(".yaml"))
    assert shipped_names("scenario") == scn and {f"exp{i}" for i in range(1, 7)} <= set(scn)
    assert shipped("dbc", "drive").samefile(os.path.join(ROOT, "dbc", "drive.dbc"))
    assert shown(str(shipped("scenario", "exp1"))) == "configs/scenarios/exp1.yaml"


def test_an_existing_path_wins_else_a_bare_name_is_shipped(tmp_path, monkeypatch):
    """Fact: --config/--scenario take an existing file first; otherwise a bare name (.yaml optional) is the
    shipped file of that name; a path with a folder part is never looked up among the shipped ones."""
    monkeypatch.chdir(tmp_path)
    assert load_config("mr-servo").source == str(shipped("config", "mr-servo"))
    assert load_scenario("exp1.yaml").source == str(shipped("scenario", "exp1"))
    with open(os.path.join(CONFIGS, "paper-viscous.yaml"), encoding="utf-8") as fh:
        (tmp_path / "mr-servo").write_text(fh.read().replace("name: paper-viscous", "name: local-file"), "utf-8")
    local = load_config("mr-servo")  # a file of that name in the working directory wins
    assert local.source == "mr-servo" and local.name == "local-file"
    with pytest.raises(ConfigError) as err:
        resolve("config", "sub/paper-viscous.yaml")
    assert err.value.problems == ["sub/paper-viscous.yaml: no such config file"]


def test_an_unknown_name_is_one_line_naming_the_shipped_ones(tmp_path):
    """Fact: a name that is neither a file nor shipped is one error line listing what is shipped; the CLI
    exits 2 without a traceback."""
    with pytest.raises(ScenarioError) as err:
        load_scenario("exp9")
    (line,) = err.value.problems
    assert line.startswith("exp9: no such scenario file, nor a shipped scenario") and "exp1, exp2" in line
    res = subprocess.run([sys.executable, "-m", "hil.cli", "simulate", "--config", "nope", "--scenario", "exp1",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert res.returncode == 2 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert "nope: no such config file, nor a shipped config of that name (shipped: friction-plate" in res.stderr


# What an sdist holds: the metadata, the packages and the two data folders (setup.py maps them).
SOURCE = ("setup.py", "pyproject.toml", "README.md", "hil", "firmware_sim", "configs", "dbc")


def _run(cmd, cwd, env, timeout=120):
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{cmd}: exit {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    return res


@pytest.mark.slow
def test_the_wheel_works_from_any_directory(tmp_path):
    """Fact: a non-editable install of the built wheel carries the configs, the scenarios and the DBC as
    package data: from an empty directory `hil experiments --quick` finds its embedded default,
    `hil simulate --scenario exp1` a shipped scenario, `hil dbc` and `firmware-sim` the shipped DBC; the
    predictive step's C source (hil/control/rti_ws.c) is in it.

    The wheel is built by pip (isolated build env, from pip's cache) from a copy of the sources; it is
    installed --no-deps into a fresh venv that sees this test venv's dependencies through a .pth line
    (their .pth hooks, such as the editable install's finder, are not run: the checkout stays out of
    reach). The compile cache is the suite's, warm or cold."""
    src = tmp_path / "src"
    src.mkdir()
    for name in SOURCE:
        if os.path.isdir(os.path.join(ROOT, name)):
            shutil.copytree(os.path.join(ROOT, name), src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(os.path.join(ROOT, name), src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "HIL_DBC", "VIRTUAL_ENV")}
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "dist"), str(src)],
         tmp_path, env, timeout=300)
    (wheel,) = (tmp_path / "dist").glob("flywheel_hil-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder, inside in (("configs", "hil/configs"), ("configs/scenarios", "hil/configs/scenarios"),
                           ("dbc", "hil/dbc")):
        for f in os.listdir(os.path.join(ROOT, folder)):
            if f.endswith((".yaml", ".dbc")):
                assert f"{inside}/{f}" in names
    assert not any(".data/" in n for n in names)  # no data-files outside the package any more
    assert "hil/control/rti_ws.c" in names  # the predictive step's C source, compiled at run time

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], tmp_path, env)
    vpy = str(venv / "bin" / "python")
    _run([sys.executable, "-m", "pip", "--python", vpy, "install", "-q", "--no-deps", str(wheel)], tmp_path, env,
         timeout=300)
    site = _run([vpy, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp_path, env).stdout
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    with open(os.path.join(site.strip(), "_test_deps.pth"), "w", encoding="utf-8") as fh:
        fh.write("".join(p + "\n" for p in sorted(deps)))

    empty = tmp_path / "empty"
    empty.mkdir()
    where = _run([vpy, "-c", "import hil.shipped as s; print(s.__file__); print(s.shipped_dir('config'))"],
                 empty, env).stdout.split()
    assert all(w.startswith(str(venv)) for w in where), where  # the wheel's files, not the checkout's
    bin_ = venv / "bin"
    exp = _run([str(bin_ / "hil"), "experiments", "--quick", "--out", "exp", "--no-progress"], empty, env, 300)
    assert "Claims of the paper" in exp.stdout
    data = json.loads((empty / "exp" / "metrics.json").read_text(encoding="utf-8"))
    assert {f"exp{i}" for i in range(1, 7)} | {"pulses", "fig3-5", "fig9-10"} == set(data["experiments"])
    assert "Config `configs/paper-viscous.yaml`" in (empty / "exp" / "report.md").read_text(encoding="utf-8")

    _run([str(bin_ / "hil"), "simulate", "--config", "paper-viscous", "--scenario", "exp1", "--out", "sim"], empty,
         env)
    assert (empty / "sim" / "telemetry.csv").stat().st_size > 0 and (empty / "sim" / "metrics.json").exists()
    dbc = _run([str(bin_ / "hil"), "dbc"], empty, env).stdout.splitlines()[0]
    assert dbc.startswith(os.path.join(site.strip(), "hil", "dbc", "drive.dbc"))

    assert "--serve-remote" in _run([str(bin_ / "firmware-sim"), "--help"], empty, env).stdout
    fw = _run([str(bin_ / "firmware-sim"), "--config", "paper-viscous", "--scenario", "exp1", "--clock", "realtime",
               "--interface", "virtual", "--channel", "t", "--duration", "0.1", "-q"], empty, env)
    assert "ready" in fw.stdout and "config paper-viscous" in fw.stdout
    assert sorted(os.listdir(empty)) == ["exp", "sim"]  # nothing looked for (or left) in the working directory
