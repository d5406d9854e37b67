"""Typed schemas for every config group. Each yaml in ``conf/`` extends one of these through its
defaults list, so a misspelled key or a wrong type fails at composition, naming the key."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class SystemConfig:
    """A `System` subclass and its parameters; sizes come from the class."""

    _target_: str = MISSING
    params: dict[str, float] = field(default_factory=dict)
    input_low: list[float] = MISSING
    input_high: list[float] = MISSING
    dt: float = MISSING
    x0: list[float] | None = None  # common initial state for verification and figures
    max_step: float | None = None  # largest RK4 step (stiff systems split each dt)


@dataclass
class StepInputsConfig:
    """Random initial states, one random constant input per trajectory."""

    _target_: str = "ssprog.data.generators.step_inputs"
    n_trajectories: int = 100
    n_steps: int = 100
    x0_low: Any = 0.0
    x0_high: Any = 10.0
    substeps: int = 2


@dataclass
class DatasetConfig:
    """Data generation plus the trajectory-wise split and batching."""

    generator: Any = MISSING
    n_val: int = 10
    n_test: int = 50
    batch_size: int = 128


@dataclass
class StepInputsDatasetConfig(DatasetConfig):
    generator: StepInputsConfig = field(default_factory=StepInputsConfig)


@dataclass
class DeepDMDConfig:
    """`ssprog.models.deepdmd.DeepKoopman`; n_states / n_inputs are filled from the system."""

    _target_: str = "ssprog.models.deepdmd.DeepKoopman"
    n_states: int = MISSING
    n_inputs: int = MISSING
    n_lift_x: int = 20
    n_lift_u: int = 10
    width: int = 64
    depth: int = 2
    activation: str = "elu"
    input_constant: bool = True
    mixed: str = "none"
    n_lift_xu: int = 10
    horizon: int = 30
    multistep_weight: float = 1.0
    lambda1: float = 0.0
    lambda2: float = 0.0


@dataclass
class AdamConfig:
    _target_: str = "torch.optim.Adam"
    _partial_: bool = True
    lr: float = 3e-3
    weight_decay: float = 0.0


@dataclass
class AdamWConfig(AdamConfig):
    _target_: str = "torch.optim.AdamW"
    weight_decay: float = 1e-4


@dataclass
class CosineConfig:
    _target_: str = "torch.optim.lr_scheduler.CosineAnnealingLR"
    _partial_: bool = True
    T_max: int = MISSING
    eta_min: float = 0.0


@dataclass
class PlateauConfig:
    _target_: str = "torch.optim.lr_scheduler.ReduceLROnPlateau"
    _partial_: bool = True
    mode: str = "min"
    factor: float = 0.5
    patience: int = 10


@dataclass
class TrainerConfig:
    """Lightning Trainer settings plus early stopping."""

    max_epochs: int = 100
    max_time: str | None = None  # "DD:HH:MM:SS"
    accelerator: str = "auto"
    devices: Any = 1
    gradient_clip_val: float | None = None
    check_val_every_n_epoch: int = 1
    log_every_n_steps: int = 10
    enable_progress_bar: bool = True
    early_stopping_patience: int | None = 30
    deterministic: bool = True


@dataclass
class VerifyConfig:
    """Verification of u* on the true ODE."""

    tol: float = 1e-9
    max_time: float = 1000.0
    true_grid: int = 41
    n_refine: int = 3
    n_random: int = 10


@dataclass
class ProgramConfig:
    """The steady-state program: objective, multistart settings and verification."""

    objective: str = "state"  # state | ratio | target_point
    target: Any = "x3"  # state name or index (numerator for ratio)
    denominator: Any = None  # ratio only
    target_values: list[float] | None = None  # target_point: values for `target_states`
    target_states: list[Any] | None = None
    sense: str = "max"
    n_grid: int = 11
    n_best: int = 3
    max_spectral_radius: float = 1.0
    verify: VerifyConfig = field(default_factory=VerifyConfig)


@dataclass
class TrackingConfig:
    """MLflow store; null URI means sqlite:///<cwd>/mlflow.db (or $MLFLOW_TRACKING_URI)."""

    tracking_uri: str | None = None
    artifact_location: str | None = None
    experiment_name: str = "ssprog"
    run_name: str | None = None
    log_model: bool = True


@dataclass
class Config:
    """The whole job."""

    system: SystemConfig = MISSING
    dataset: Any = MISSING
    model: Any = MISSING
    optimizer: Any = MISSING
    scheduler: Any = None
    trainer: TrainerConfig = MISSING
    program: ProgramConfig = MISSING
    tracking: TrackingConfig = MISSING
    seed: int = 0
    torch_threads: int | None = None


def register() -> None:
    """Register every schema with Hydra's ConfigStore (the yaml files refer to them)."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(group="system", name="system_schema", node=SystemConfig)
    cs.store(group="dataset", name="step_inputs_schema", node=StepInputsDatasetConfig)
    cs.store(group="model", name="deepdmd_schema", node=DeepDMDConfig)
    cs.store(group="optimizer", name="adam_schema", node=AdamConfig)
    cs.store(group="optimizer", name="adamw_schema", node=AdamWConfig)
    cs.store(group="scheduler", name="cosine_schema", node=CosineConfig)
    cs.store(group="scheduler", name="plateau_schema", node=PlateauConfig)
    cs.store(group="trainer", name="trainer_schema", node=TrainerConfig)
    cs.store(group="program", name="program_schema", node=ProgramConfig)
    cs.store(group="tracking", name="tracking_schema", node=TrackingConfig)
