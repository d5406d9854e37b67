"""Bad input: each gives one line ``ssprog: error: <key>: <message>`` (exit 2) before any work,
and leaves the MLflow store as it was (no run; a run named by ``resume`` untouched)."""

from __future__ import annotations

import filecmp
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
import torch
from conftest import compose_config
from hydra.utils import instantiate
from omegaconf import OmegaConf
from runstate import runs

import ssprog.config.resources as resources_module
import ssprog.pipeline as pipeline
from ssprog import cli
from ssprog.config.validate import (
    ACCEPTS_INF,
    ConfigError,
    check_values,
    estimator_node,
    validate,
)
from ssprog.models.serialize import load_model
from ssprog.tracking import ensure_experiment

PREFIX = "ssprog: error: "

# (overrides on top of the tiny job, the start of the one line expected after PREFIX)
CASES = [
    # unknown config group options
    (["system=nope"], "system: unknown option 'nope' (available: "),
    (["model=nope"], "model: unknown option 'nope' (available: "),
    (["program=nope"], "program: unknown option 'nope' (available: maximize"),
    (["experiment=nope"], "experiment: unknown option 'nope' (available: "),
    # misspelled keys, also through `+key=value`, which bypasses Hydra's struct check
    (["model.widht=3"], "model.widht: Key 'widht' not in 'DeepDMDConfig'"),
    (
        ["+model.widht=3"],
        "model.widht: unknown key (not in DeepDMDConfig); did you mean model.width?",
    ),
    (["+foo=1"], "foo: unknown key (not in Config)"),
    (
        ["+trainer.max_epoch=5"],
        "trainer.max_epoch: unknown key (not in TrainerConfig); did you mean trainer.max_epochs?",
    ),
    (["+system.params.k9=1"], "system.params.k9: unknown parameter for system 'iffl'"),
    (["model.width"], "Error parsing override 'model.width'"),
    # wrong types
    (
        ["model.width=abc"],
        "model.width: Value 'abc' of type 'str' could not be converted to Integer",
    ),
    (["system.dt=fast"], "system.dt: Value 'fast' of type 'str' could not be converted to Float"),
    (["system.input_low=3"], "system.input_low: Invalid value assigned: int is not a ListConfig"),
    (
        ["trainer.max_epochs=1.5"],
        "trainer.max_epochs: Value '1.5' of type 'float' could not be converted to Integer",
    ),
    # out-of-range values
    (["system.dt=0"], "system.dt: must be > 0, got 0.0"),
    (["system.dt=-0.1"], "system.dt: must be > 0, got -0.1"),
    (
        ["system.input_low=[5,0]", "system.input_high=[1,10]"],
        "system.input_low[0]=5.0 is above system.input_high[0]=1.0",
    ),
    (
        ["program.target=x9"],
        "program.target: unknown target state 'x9' for system 'iffl' (states: x0, x1, x2, x3, x4)",
    ),
    (["program.target=7"], "program.target: unknown target state 7 for system 'iffl'"),
    (["program.target=-1"], "program.target: unknown target state -1 for system 'iffl'"),
    (
        ["program.objective=ratio", "program.denominator=x7"],
        "program.denominator: unknown target state 'x7'",
    ),
    (
        ["dataset.generator.n_trajectories=0"],
        "dataset.generator.n_trajectories: must be >= 1, got 0",
    ),
    (
        ["dataset.generator.n_trajectories=-5"],
        "dataset.generator.n_trajectories: must be >= 1, got -5",
    ),
    (["dataset.n_test=0"], "dataset.n_test: need n_val >= 0 and n_test >= 1, got 2, 0"),
    (
        ["dataset.n_test=10"],
        "dataset.n_test: n_val=2 + n_test=10 leave no training trajectory out of 12",
    ),
    (["model.horizon=30"], "model.horizon: 30 is longer than the trajectories (29 transitions)"),
    (["optimizer.lr=0"], "optimizer.lr: must be > 0, got 0.0"),
    (["program.sense=up"], "program.sense: must be 'max' or 'min', got 'up'"),
    (["tracking.tracking_uri=mlruns"], "tracking.tracking_uri: 'mlruns' is not a URI"),
    (
        ["dataset=ramp_inputs", "dataset.generator.input_scale=lin"],
        "dataset.generator.input_scale: must be 'linear' or 'log', got 'lin'",
    ),
    (
        ["dataset=ramp_inputs", "dataset.generator.input_scale=log"],
        "dataset.generator.input_scale: log needs system.input_low > 0, got [0.0, 0.0]",
    ),
    (
        ["dataset=ramp_inputs", "dataset.generator.start=middle"],
        "dataset.generator.start: must be one of ['random', 'low', 'below'], got 'middle'",
    ),
    (
        ["dataset.generator.on_class=true"],
        "dataset.generator.on_class: system 'iffl' has no conservation laws, "
        "so no class to draw on",
    ),
    (["model.conserve=true"], "model.conserve: system 'iffl' has no conservation laws to keep"),
    (["model.rest_weight=-1"], "model.rest_weight: >= 0"),
    (
        ["tracking.checkpoint_every_n_epochs=-1"],
        "tracking.checkpoint_every_n_epochs: must be >= 0 (0: only at the end), got -1",
    ),
    # issue 18: refused before any run (more in test_bad_values_are_refused_by_validate)
    (
        ["program.max_spectral_radius=nan"],
        "program.max_spectral_radius: must be a finite number, got nan",
    ),
    (["model.width=-4"], "model.width: must be >= 1, got -4"),
    (["tracking.experiment_name=''"], "tracking.experiment_name: must not be empty: ''"),
    (["trainer.max_time=1:2"], "trainer.max_time: must be DD:HH:MM:SS (e.g. 00:12:00:00)"),
]


def ssprog_cli(argv: list[str], monkeypatch, capsys, tmp_path) -> tuple[int, list[str]]:
    """Run the console entry point in-process; its exit code and stderr lines."""
    monkeypatch.chdir(tmp_path)  # Hydra's output directory
    monkeypatch.setattr(sys, "argv", ["ssprog", *argv])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    return exc.value.code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("overrides, message", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_input_is_one_line_naming_the_key(
    overrides, message, tiny, store, monkeypatch, capsys, tmp_path, _empty_store_db
):
    code, err = ssprog_cli([*tiny, *overrides], monkeypatch, capsys, tmp_path)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(PREFIX + message), err[0]
    # nothing ran: the store is byte for byte the empty one it was
    assert filecmp.cmp(tmp_path / "mlflow.db", _empty_store_db, shallow=False)


def test_sweep_error_names_the_bad_job(tiny, monkeypatch, capsys, tmp_path):
    code, err = ssprog_cli(["-m", *tiny, "model.horizon=5,30"], monkeypatch, capsys, tmp_path)
    assert code == 2 and len(err) == 1
    assert "model.horizon=30): model.horizon: 30 is longer than the trajectories" in err[0]


@pytest.mark.slow
def test_console_script_prints_one_line(tmp_path):
    """The installed ``ssprog`` script itself (not Hydra's multi-line report)."""
    proc = subprocess.run(
        [Path(sys.executable).parent / "ssprog", "system=nope"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"{PREFIX}system: unknown option 'nope' (available: "
        f"{proc.stderr.split('(available: ')[1].strip()}"
    ]
    assert "iffl" in proc.stderr and "_schema" not in proc.stderr


def test_api_callers_get_the_same_checks(tiny, store):
    """run_job / validate refuse what the CLI refuses (sweeps and notebooks call them)."""
    for overrides, message in (
        (["+foo=1"], "foo: unknown key"),
        (["+program.verify.tolx=1"], "program.verify.tolx: unknown key"),
        (["system.dt=0"], "system.dt: must be > 0"),
    ):
        with pytest.raises(ConfigError, match=message):
            pipeline.run_job(compose_config([*tiny, *overrides]))
    assert runs(store) == []


# ---- issue 18: every bad value refused by validate, before a run exists --------------------

MORE_THAN = "more than the "  # ... GiB of memory available (the machine's)

# (overrides on top of the tiny job, the start of the ConfigError's text)
VALUE_CASES = [
    # non-finite floats, anywhere in the composed config
    (["program.max_spectral_radius=inf"], "program.max_spectral_radius: must be a finite number"),
    (["optimizer.lr=inf"], "optimizer.lr: must be a finite number, got inf"),
    (["optimizer.lr=nan"], "optimizer.lr: must be a finite number, got nan"),
    (["system.dt=inf"], "system.dt: must be a finite number, got inf"),
    (["system.x0=[0,0,nan,0,0]"], "system.x0[2]: must be a finite number, got nan"),
    (["system.input_high=[10,inf]"], "system.input_high[1]: must be a finite number, got inf"),
    (
        [
            "program.objective=target_point",
            "program.target_states=[x3]",
            "program.target_values=[nan]",
        ],
        "program.target_values[0]: must be a finite number, got nan",
    ),
    (["model.lambda1=nan"], "model.lambda1: must be a finite number, got nan"),
    (["program.verify.max_time=inf"], "program.verify.max_time: must be a finite number"),
    (["dataset.generator.x0_high=inf"], "dataset.generator.x0_high: must be a finite number"),
    (
        ["model=edmdc_rbf", "model.x_observables.0.width=nan"],
        "model.x_observables[0].width: must be a finite number, got nan",
    ),
    # a ratio of a state to itself
    (
        ["program.objective=ratio", "program.denominator=x3"],
        "program.denominator: is the numerator program.target (x3): the ratio is 1",
    ),
    (
        ["program.objective=ratio", "program.denominator=3"],
        "program.denominator: is the numerator program.target (x3)",
    ),
    # out-of-range integers (and a few floats), each naming its own key
    (["model.width=0"], "model.width: must be >= 1, got 0"),
    (["model.depth=-1"], "model.depth: must be >= 0, got -1"),
    (["model.n_lift_u=-1"], "model.n_lift_u: must be >= 0, got -1"),
    (["program.verify.n_refine=-1"], "program.verify.n_refine: must be >= 0, got -1"),
    (["program.n_best=0"], "program.n_best: must be >= 1, got 0"),
    (["seed=-1"], "seed: must be >= 0, got -1"),
    (["seed=4294967296"], "seed: must be <= 4294967295, got 4294967296"),
    (["torch_threads=0"], "torch_threads: must be >= 1, got 0"),
    (["dataset.generator.substeps=0"], "dataset.generator.substeps: must be >= 1, got 0"),
    (["dataset.n_val=-1"], "dataset.n_val: must be >= 0, got -1"),
    (["trainer.check_val_every_n_epoch=0"], "trainer.check_val_every_n_epoch: must be >= 1"),
    (["trainer.devices=0"], "trainer.devices: must be a count >= 1, -1 (all), 'auto' or a list"),
    (["trainer.devices=-3"], "trainer.devices: must be a count >= 1, -1 (all), 'auto' or a list"),
    (["model=dmdc", "model.rank=0"], "model.rank: must be >= 1, got 0"),
    (
        ["model=edmdc", "model.x_observables.0.degree=0"],
        "model.x_observables[0].degree: must be >= 1, got 0",
    ),
    (["scheduler=plateau", "scheduler.factor=1.5"], "scheduler.factor: must be < 1, got 1.5"),
    # settings that used to fail only inside the run
    (["trainer.max_time=abc"], "trainer.max_time: must be DD:HH:MM:SS (e.g. 00:12:00:00)"),
    (["trainer.max_time=00:00:00:00"], "trainer.max_time: must be longer than 0"),
    (["trainer.accelerator=tpu_nope"], "trainer.accelerator: unknown 'tpu_nope' (known: auto,"),
    (
        ["dataset.generator.x0_low=5", "dataset.generator.x0_high=1"],
        "dataset.generator.x0_low=5.0 is above dataset.generator.x0_high=1.0",
    ),
    (
        ["dataset.generator.x0_low=[0,0,9,0,0]", "dataset.generator.x0_high=[1,1,1,1,1]"],
        "dataset.generator.x0_low[2]=9.0 is above dataset.generator.x0_high[2]=1.0",
    ),
    (
        ["dataset.generator.x0_low=abc"],
        "dataset.generator.x0_low: must be a number or a list of 5 numbers (one per state)",
    ),
    (
        ["dataset=ramp_inputs", "dataset.generator.tau_low=500", "dataset.generator.tau_high=100"],
        "dataset.generator.tau_low: 500.0 is above dataset.generator.tau_high=100.0",
    ),
    (["system.params.k1=-1"], "system.params.k1: must be >= 0, got -1.0"),
    (
        ["dataset.generator.n_trajectories=1000000000", "dataset.n_val=2", "dataset.n_test=4"],
        "dataset.generator: 1000000000 trajectories x 30 samples x 7 states and inputs x 8 bytes"
        f" = 1.53 TiB, {MORE_THAN}",
    ),
    (
        ["program.verify.true_grid=1000000"],
        "program.verify.true_grid: 1000000^2 = 1000000000000 grid points x 7 states and inputs"
        f" x 8 bytes = 50.9 TiB, {MORE_THAN}",
    ),
]


@pytest.mark.parametrize(
    "overrides, message", VALUE_CASES, ids=[" ".join(c[0]) for c in VALUE_CASES]
)
def test_bad_values_are_refused_by_validate(overrides, message, tiny):
    with pytest.raises(ConfigError) as exc:
        validate(compose_config([*tiny, *overrides]))
    assert str(exc.value).startswith(message), exc.value


def test_non_finite_check_walks_every_key_and_spares_documented_inf():
    """The walk sees nested lists of dicts; only keys in ACCEPTS_INF may be inf (never NaN)."""
    cfg = OmegaConf.create({"a": [{"b": [1.0, float("-inf")]}]})
    with pytest.raises(ConfigError, match=r"^a\[0\]\.b\[1\]: must be a finite number, got -inf"):
        check_values(cfg)
    assert "search.timeout_s" in ACCEPTS_INF
    check_values(OmegaConf.create({"search": {"timeout_s": float("inf")}}))
    with pytest.raises(ConfigError, match=r"^search.timeout_s: must be a finite number, got nan"):
        check_values(OmegaConf.create({"search": {"timeout_s": float("nan")}}))


def test_an_interpolated_key_is_named_by_its_source(tiny):
    """scheduler.T_max is ${trainer.max_epochs}: the error names the key the user set."""
    with pytest.raises(ConfigError, match=r"^trainer.max_epochs: must be >= 1, got 0"):
        validate(compose_config([*tiny, "trainer.max_epochs=0"]))


@pytest.mark.parametrize("name", ["gpu", "cuda", "mps"])
def test_an_accelerator_this_machine_lacks_is_refused(name, tiny):
    from lightning.pytorch.accelerators import CUDAAccelerator, MPSAccelerator

    here = {"gpu": CUDAAccelerator.is_available() or MPSAccelerator.is_available()}
    here |= {"cuda": CUDAAccelerator.is_available(), "mps": MPSAccelerator.is_available()}
    if here[name]:
        pytest.skip(f"this machine has {name}")
    with pytest.raises(ConfigError) as exc:
        validate(compose_config([*tiny, f"trainer.accelerator={name}"]))
    assert str(exc.value) == (
        f"trainer.accelerator: {name!r} is not available on this machine (use auto or cpu)"
    )
    # a closed-form model is not trained by Lightning: its trainer settings are not used
    validate(compose_config([*tiny, "model=dmdc", f"trainer.accelerator={name}"]))


def test_more_devices_than_the_machine_has_are_refused(tiny, monkeypatch):
    from lightning.pytorch.accelerators import CUDAAccelerator

    monkeypatch.setattr(CUDAAccelerator, "is_available", staticmethod(lambda: True))
    monkeypatch.setattr(CUDAAccelerator, "auto_device_count", staticmethod(lambda: 1))
    validate(compose_config([*tiny, "trainer.accelerator=cuda", "trainer.devices=1"]))
    for devices, shown in (("2", "2"), ("[0,3]", "[0, 3]")):
        cfg = compose_config([*tiny, "trainer.accelerator=cuda", f"trainer.devices={devices}"])
        with pytest.raises(ConfigError) as exc:
            validate(cfg)
        assert str(exc.value) == (
            f"trainer.devices: asks for {shown} but this machine has 1 cuda device(s)"
        )


def test_cpu_devices_are_a_count_of_processes(tiny):
    for devices in ("-1", "[0,1]"):
        cfg = compose_config([*tiny, "trainer.accelerator=cpu", f"trainer.devices={devices}"])
        with pytest.raises(ConfigError, match="^trainer.devices: on the CPU, must be a count"):
            validate(cfg)


def test_memory_estimate_is_checked_against_the_memory_available(tiny, monkeypatch):
    """The tiny job's data: 12 trajectories x 30 samples x 7 columns x 8 bytes = 20160 bytes
    (its grids are smaller); with that much memory it passes, with a byte less it is refused."""
    assert (resources_module.available_memory() or 0) > 2**20  # this machine reports its memory
    monkeypatch.setattr(resources_module, "available_memory", lambda: 20160)
    validate(compose_config(tiny))
    monkeypatch.setattr(resources_module, "available_memory", lambda: 20159)
    with pytest.raises(ConfigError) as exc:
        validate(compose_config(tiny))
    assert str(exc.value) == (
        "dataset.generator: 12 trajectories x 30 samples x 7 states and inputs x 8 bytes "
        "= 19.7 KiB, more than the 19.7 KiB of memory available"
    )


# ---- the tracking store ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "uri, message",
    [
        (
            "http://127.0.0.1:9",
            "tracking.tracking_uri: cannot use MLflow store 'http://127.0.0.1:9'",
        ),
        ("sqlite:///{tmp}/a-file/mlflow.db", "tracking.tracking_uri: cannot "),
    ],
)
def test_unreachable_store_fails_fast_before_training(uri, message, monkeypatch, capsys, tmp_path):
    stages = []
    monkeypatch.setattr(pipeline, "_run_stages", lambda *a, **k: stages.append(1))
    t0 = time.perf_counter()
    (tmp_path / "a-file").write_text("a file where a directory should be")
    uri = uri.format(tmp=tmp_path)
    code, err = ssprog_cli(
        ["experiment=tiny", f"tracking.tracking_uri={uri}"], monkeypatch, capsys, tmp_path
    )
    elapsed = time.perf_counter() - t0
    assert code == 2 and len(err) == 1 and err[0].startswith(PREFIX + message), err
    assert stages == []  # no data, no training
    assert elapsed < 30  # no minutes of retries (measured: well under a second of it)


# ---- resume: missing run, corrupt / pickled / mismatched checkpoint, changed config ----------


class _Evil:
    """Unpickling this would create a marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def _killed_run(
    store: str,
    tmp_path: Path,
    checkpoint: bytes | object | None,
    params: dict[str, str] | None = None,
) -> str:
    """A KILLED run in ``store`` with ``checkpoints/last.ckpt`` (raw bytes or torch.save'd)."""
    exp = ensure_experiment(store, "ssprog")
    client = mlflow.MlflowClient(store)
    rid = client.create_run(exp).info.run_id
    for k, v in (params or {}).items():
        client.log_param(rid, k, v)
    if checkpoint is not None:
        path = tmp_path / "ckpt" / "last.ckpt"
        path.parent.mkdir(exist_ok=True)
        if isinstance(checkpoint, bytes):
            path.write_bytes(checkpoint)
        else:
            torch.save(checkpoint, path)
        client.log_artifact(rid, str(path), artifact_path="checkpoints")
    client.set_terminated(rid, "KILLED")
    return rid


@pytest.fixture(scope="module")
def checkpoints() -> dict[int, dict]:
    """Lightning-like checkpoints (state_dict, epoch) of the tiny model at widths 16 and 8."""
    out = {}
    for width in (16, 8):
        cfg = compose_config(["experiment=tiny", f"model.width={width}"])
        validate(cfg)
        net = instantiate(estimator_node(cfg.model))
        state = {f"net.{k}": t for k, t in net.state_dict().items()}
        out[width] = {"epoch": 1, "state_dict": state}
    return out


@pytest.mark.parametrize(
    "case",
    ["no run", "finished", "no checkpoint", "corrupt", "pickle", "mismatch", "changed config"],
)
def test_bad_resume_is_refused_and_leaves_the_run_as_it_was(
    case, tiny, store, monkeypatch, capsys, tmp_path, checkpoints
):
    marker = tmp_path / "pickle-code-ran"
    ckpt = {
        "no checkpoint": None,
        "corrupt": b"\x80\x02not a checkpoint at all",
        "pickle": {"epoch": 1, "state_dict": {}, "x": _Evil(marker)},
        "mismatch": checkpoints[8],
    }.get(case, checkpoints[16])
    rid = _killed_run(
        store, tmp_path, ckpt, params={"model.width": "8"} if case == "changed config" else None
    )
    if case == "finished":
        mlflow.MlflowClient(store).set_terminated(rid, "FINISHED")
    target = "0123456789abcdef" if case == "no run" else rid
    expected = {
        "no run": f"resume: no run '{target}' in the tracking store {store}",
        "finished": f"resume: run {rid} is FINISHED; nothing to resume",
        "no checkpoint": f"resume: run {rid} has no checkpoints/last.ckpt artifact",
        "corrupt": f"resume: checkpoints/last.ckpt of run {rid} is not a readable checkpoint (",
        "pickle": f"resume: checkpoints/last.ckpt of run {rid} is not a readable checkpoint "
        "(refused by torch's weights-only loader: Unsupported global: GLOBAL",
        "mismatch": f"resume: checkpoints/last.ckpt of run {rid} does not match the configured "
        "model: net.",
        "changed config": f"resume: model.width is 16 but run {rid} used 8 (only trainer.*, "
        "tracking.* and torch_threads may change on resume)",
    }[case]
    if case == "corrupt":  # through the console script: one line, exit 2
        code, err = ssprog_cli([*tiny, f"resume={target}"], monkeypatch, capsys, tmp_path)
        assert code == 2 and len(err) == 1 and err[0].startswith(PREFIX + expected), err
    else:  # the same ConfigError, straight from run_job (cheaper: no second composition)
        with pytest.raises(ConfigError) as exc:
            pipeline.run_job(compose_config([*tiny, f"resume={target}"]))
        assert str(exc.value).startswith(expected) and "\n" not in str(exc.value), exc.value
    assert not marker.exists()  # no pickled code ran
    (run,) = runs(store)  # no new run; the named one is as it was
    assert run.info.status == ("FINISHED" if case == "finished" else "KILLED")
    assert "error" not in run.data.tags


# ---- model files -------------------------------------------------------------------------------


def test_model_file_with_pickled_code_is_refused(tmp_path):
    marker = tmp_path / "pickle-code-ran"
    path = tmp_path / "koopman.pt"
    torch.save({"class": "ssprog.models.dmdc.DMDc", "init": {}, "state": _Evil(marker)}, path)
    refused = r"not a readable ssprog model file \(refused by torch's weights-only loader: Unsup"
    with pytest.raises(ValueError, match=refused):
        load_model(path)
    assert not marker.exists()
    torch.save({"class": "subprocess.Popen", "init": {"args": ["true"]}, "state": {}}, path)
    with pytest.raises(ValueError, match=r"refusing to load class 'subprocess.Popen' \(known: "):
        load_model(path)


@pytest.mark.parametrize(
    "blob, refused",
    [
        # a callable reachable inside ssprog (Hydra's instantiate, imported by the config
        # layer) that would build whatever _target_ the file carries: not a registered class
        (
            {
                "class": "ssprog.config.validate.instantiate",
                "init": {"config": {"_target_": "pathlib.Path.touch", "self": "MARKER"}},
            },
            r"refusing to load class 'ssprog.config.validate.instantiate' \(known: ",
        ),
        (
            {"class": "ssprog.models.deepdmd.copy", "init": {}},
            r"refusing to load class 'ssprog.models.deepdmd.copy'",
        ),
        # a registered class, but arguments that no constructor declares or that carry a target
        (
            {
                "class": "ssprog.models.dmdc.DMDc",
                "init": {"n_states": 5, "n_inputs": 2, "_target_": "pathlib.Path.touch"},
            },
            r"DMDc takes no argument\(s\) \['_target_'\]",
        ),
        (
            {
                "class": "ssprog.models.deepdmd.DeepKoopman",
                "init": {
                    "n_states": 5,
                    "n_inputs": 2,
                    "x_observables": [{"_target_": "pathlib.Path.touch", "self": "MARKER"}],
                },
            },
            r"refusing its constructor arguments: init.x_observables\[0\]: key '_target_'",
        ),
    ],
)
def test_a_model_file_cannot_choose_what_code_runs(tmp_path, blob, refused):
    """Only the registered estimator classes load, with plain arguments of their own
    signature: a crafted file (its payload would create a marker file) is refused."""
    marker = tmp_path / "marker-file"
    text = repr(blob).replace("MARKER", str(marker))
    path = tmp_path / "koopman.pt"
    torch.save({**eval(text), "state": {}}, path)  # noqa: S307 - the test's own literal
    with pytest.raises(ValueError, match=refused):
        load_model(path)
    assert not marker.exists()
