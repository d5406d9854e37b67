"""The config tree lives in the checkout's top-level ``conf/``, ships inside the package as
``ssprog.conf`` (``src/ssprog/conf`` links to it; found as ``pkg://ssprog.conf``), and
a user's own folder is added with Hydra's ``--config-dir DIR`` / ``-cd DIR``: the precheck
composes exactly what the app composes."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from hydra import compose
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

import ssprog
from ssprog import cli
from ssprog.conf import CONF_DIR, CONF_PATH
from ssprog.config.precheck import config_dir_option, first_error, initialize_search_path


@pytest.fixture
def user_dir(tmp_path) -> Path:
    """A user's config folder: a new system ``mysys`` (the IFFL with k0 = 7.5) and an
    ``iffl.yaml`` of its own, which the package's file shadows (as Hydra orders them)."""
    iffl = (CONF_DIR / "system" / "iffl.yaml").read_text()
    assert "  k0: 1.0\n" in iffl
    (tmp_path / "mine" / "system").mkdir(parents=True)
    (tmp_path / "mine" / "system" / "mysys.yaml").write_text(iffl.replace("k0: 1.0", "k0: 7.5"))
    (tmp_path / "mine" / "system" / "iffl.yaml").write_text(iffl.replace("k0: 1.0", "k0: 3.0"))
    return tmp_path / "mine"


def test_the_tree_is_inside_the_package():
    assert (Path(ssprog.__file__).resolve().parent / "conf").resolve() == CONF_DIR
    assert CONF_PATH == "pkg://ssprog.conf" and (CONF_DIR / "config.yaml").is_file()


@pytest.mark.parametrize(
    "argv, rest, found",
    [
        (["-cd", "D", "a=1"], ["a=1"], "D"),
        (["a=1", "--config-dir", "D"], ["a=1"], "D"),
        (["--config-dir=D", "-m", "a=1,2"], ["-m", "a=1,2"], "D"),
        (["-cd", "A", "-cd=B"], [], "B"),  # the last one, as argparse takes it
        (["a=1", "-cd"], ["a=1", "-cd"], None),  # no value: left for Hydra to report
        (["a=1"], ["a=1"], None),
    ],
)
def test_config_dir_option_is_parsed_as_hydra_does(argv, rest, found):
    assert config_dir_option(argv) == (rest, found)


def test_precheck_finds_a_system_in_the_users_folder(user_dir, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    unknown = first_error(["system=mysys"], CONF_DIR)
    assert unknown.startswith("system: unknown option 'mysys' (available: ")
    for flag in (["-cd", str(user_dir)], ["--config-dir", "mine"], [f"--config-dir={user_dir}"]):
        assert first_error([*flag, "system=mysys"], CONF_DIR) is None, flag
    # a bad value is still named, in a sweep over the user's and the package's systems
    err = first_error(
        ["-m", "-cd", str(user_dir), "system=mysys,iffl", "system.dt=0.2,fast"], CONF_DIR
    )
    assert err.startswith("job 1 (system=mysys system.dt=fast): system.dt: Value 'fast'"), err
    missing = first_error(["-cd", str(tmp_path / "nope"), "system=mysys"], CONF_DIR)
    assert missing == f"--config-dir: {str(tmp_path / 'nope')!r} is not a directory"


def test_precheck_composes_what_the_app_composes(user_dir, tmp_path, monkeypatch, capsys):
    """The app's ``--cfg job`` and the precheck's search path give the same tree: the user's
    system is found and the package's own iffl.yaml wins over the user's copy."""
    monkeypatch.chdir(tmp_path)
    for system, k0 in (("mysys", 7.5), ("iffl", 1.0)):
        argv = ["-cd", str(user_dir), f"system={system}", "experiment=tiny"]
        monkeypatch.setattr(sys, "argv", ["ssprog", *argv, "--cfg", "job"])
        GlobalHydra.instance().clear()
        try:
            cli.main()
        finally:
            GlobalHydra.instance().clear()
        shown = capsys.readouterr().out
        with initialize_search_path(CONF_DIR, str(user_dir)):
            ours = OmegaConf.to_yaml(compose(config_name="config", overrides=argv[2:]))
        assert shown == ours
        assert OmegaConf.create(ours).system.params.k0 == k0
