"""Typed schemas for every config group. Each yaml in ``conf/`` extends one of these
through its defaults list, so a misspelled key or a wrong type fails at composition, naming
the key."""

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
    # plausible [low, high] per state (null on a side: unbounded); u*'s predicted steady state
    # outside is flagged (plausibility in programming.json and the summary), null: none
    state_bounds: list[Any] | None = None  # checked by System (nested types: OmegaConf)
    # data generation: rk4 (fixed steps, max_step) | bdf | radau (scipy, adaptive implicit)
    integrator: str = "rk4"
    # true steady states: simulate (RK4 until at rest) | root (settle_time of simulation, then
    # Newton on f(x, u) = 0 where the root attracts); settle_time null: 10 dt
    steady_state: str = "simulate"
    settle_time: float | None = None


@dataclass
class SBMLSystemConfig(SystemConfig):
    """`ssprog.systems.sbml.SBMLSystem`: a model file, its inducer ids and the state species."""

    _target_: str = "ssprog.systems.sbml.SBMLSystem"
    path: str = MISSING  # .xml / .sbml (SBML) or .ant (Antimony)
    inputs: list[str] = MISSING  # global parameters or boundary species held constant
    input_scale: str = "linear"  # linear | log: how the data generators draw input values
    states: list[str] | None = None  # floating species (null: all, in model order)
    outputs: list[str] | None = None  # ids reported alongside the states (null: none)


@dataclass
class StepInputsConfig:
    """Random initial states, one random constant input per trajectory."""

    _target_: str = "ssprog.data.generators.step_inputs"
    n_trajectories: int = 100
    n_steps: int = 100
    x0_low: Any = 0.0
    x0_high: Any = 10.0
    substeps: int = 2
    n_unforced: int = 0  # extra trajectories with u = 0 (two-stage DMDc)
    on_class: bool = False  # initial states with the conserved totals of system.x0


@dataclass
class RampInputsConfig:
    """Random initial states, one saturating monotone ramp input per trajectory."""

    _target_: str = "ssprog.data.generators.ramp_inputs"
    n_trajectories: int = 80
    n_steps: int = 1000
    x0_low: Any = 0.0
    x0_high: Any = 1.0
    tau_low: float = 100.0
    tau_high: float = 2000.0
    substeps: int = 1
    input_scale: str = "linear"  # linear | log: how the ramps' start and end values are drawn
    start: str = "random"  # random (a <= b, two draws) | low (from input_low) | below
    on_class: bool = False  # initial states with the conserved totals of system.x0


@dataclass
class CsvConfig:
    """Measured trajectories from a CSV file (long form; see ssprog.data.measured)."""

    _target_: str = "ssprog.data.measured.read_trajectories_csv"
    path: str = MISSING
    trajectory_column: str = "trajectory"
    time_column: str = "time"
    dt_rtol: float = 1e-6


@dataclass
class DatasetConfig:
    """Data generation plus the trajectory-wise split and batching."""

    generator: Any = MISSING
    n_val: int = 10
    n_test: int = 50
    batch_size: int = 128
    # Gaussian measurement noise on the training / validation states (test stays noise-free):
    # relative: sigma * each state's std over the dataset; absolute: sigma in state units
    noise: float = 0.0
    noise_kind: str = "relative"  # relative | absolute


@dataclass
class StepInputsDatasetConfig(DatasetConfig):
    generator: StepInputsConfig = field(default_factory=StepInputsConfig)


@dataclass
class RampInputsDatasetConfig(DatasetConfig):
    generator: RampInputsConfig = field(default_factory=RampInputsConfig)


@dataclass
class CsvDatasetConfig(DatasetConfig):
    generator: CsvConfig = field(default_factory=CsvConfig)


@dataclass
class EnsembleKeys:
    """Keys every model choice has beside its constructor's: an ensemble of ``ensemble``
    members from seeds seed, seed + 1, ... (``bootstrap``: each on a resample of the training
    trajectories); ``ensemble_training``: ``batched`` trains deepDMD members as one grouped
    model where they can be grouped (`ssprog.models.ensemble`), else one after another as
    ``sequential``; read by the job, not passed to the estimator."""

    ensemble: int = 1
    bootstrap: bool = False
    ensemble_training: str = "batched"


@dataclass
class DeepDMDConfig(EnsembleKeys):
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
    mixed_inputs: int | None = None  # separable mixed forms: first k psi_u features (null: all)
    horizon: int = 20
    multistep_weight: float = 1.0
    lambda1: float = 0.0
    lambda2: float = 0.0
    stability_weight: float | None = None  # sep_ux: penalty on rho(A(u)) > stability_radius
    # (null: 10 for sep_ux, 0 otherwise)
    stability_radius: float = 0.98
    stability_penalty: str = "squared"  # squared | linear (exact penalty) excess over the radius
    conserve: bool = False  # keep the system's conserved totals exactly (rows set from data)
    rest_weight: float = 0.0  # loss on the model's steady state vs the data's rest states
    rest_tol: float = 1e-6  # a training trajectory is at rest if its last step changes < this
    # fixed EDMD observables between z and the network's (e.g. kind: hill); [] = none
    x_observables: list[ObservableConfig] = field(default_factory=list)
    u_observables: list[ObservableConfig] = field(default_factory=list)  # fixed, in psi_u


@dataclass
class ObservableConfig:
    """One EDMD feature map (`ssprog.models.dictionaries.build_features`); the rbf keys are
    read only by kind=rbf, degree only by the polynomial kinds."""

    kind: str = "monomials"  # identity | monomials | hermite | legendre | rbf | hill
    degree: int = 2
    interactions: bool = True  # polynomials: false keeps only univariate terms p_k(z_i)
    rbf: str = "gaussian"  # gaussian | thinplate
    n_centres: int = 10
    centres: str = "kmeans"  # kmeans | random
    width: float = 1.0
    seed: int = 0
    K: list[float] = field(default_factory=lambda: [0.1, 1.0, 10.0])  # hill: physical units
    hill: float = 1.0  # hill: exponent
    form: str = "repressing"  # hill: repressing K^h/(K^h+x^h) | activating x^h/(K^h+x^h)


@dataclass
class DMDcConfig(EnsembleKeys):
    """`ssprog.models.dmdc.DMDc`: x+ = A x + B u (+ c) by least squares."""

    _target_: str = "ssprog.models.dmdc.DMDc"
    n_states: int = MISSING
    n_inputs: int = MISSING
    affine: bool = False
    rank: int | None = None
    two_stage: bool = False  # A from unforced trajectories first (dataset.generator.n_unforced)


@dataclass
class EDMDcConfig(EnsembleKeys):
    """`ssprog.models.edmdc.EDMDc`: state-inclusive dictionaries, optional bilinear terms."""

    _target_: str = "ssprog.models.edmdc.EDMDc"
    n_states: int = MISSING
    n_inputs: int = MISSING
    x_observables: list[ObservableConfig] = field(
        default_factory=lambda: [ObservableConfig(kind="monomials", degree=2)]
    )
    u_observables: list[ObservableConfig] = field(
        default_factory=lambda: [ObservableConfig(kind="monomials", degree=4)]
    )
    input_constant: bool = True
    mixed: str = "none"  # none | sep_ux (bilinear, u-major) | sep_xu
    alpha: float = 0.0  # Tikhonov
    rank: int | None = None  # truncated SVD
    mixed_inputs: int | None = None  # bilinear forms: first k psi_u features (null: all)
    alpha_mixed: float | None = None  # bilinear forms: Tikhonov weight of Kxu (null: alpha)


@dataclass
class AdamConfig:
    _target_: str = "torch.optim.Adam"
    _partial_: bool = True
    lr: float = 1e-2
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

    max_epochs: int = 80
    max_time: str | None = None  # "DD:HH:MM:SS"
    accelerator: str = "auto"
    devices: Any = 1
    gradient_clip_val: float | None = None
    check_val_every_n_epoch: int = 1
    log_every_n_steps: int = 10
    enable_progress_bar: bool | None = None  # null: the bar on a terminal, else lines
    early_stopping_patience: int | None = 30
    diverge_patience: int = 3  # epochs in a row with overflowing validation rollouts -> FAILED
    deterministic: bool = True
    # training speed, opt-in (benchmarks/README.md, issue 21): windows drawn per
    # epoch (null: all), batches indexed from tensors (no DataLoader), each window lifted once
    windows_per_epoch: int | None = None
    tensor_batches: bool = False
    reuse_lifts: bool = False
    # lightning: a Lightning Trainer | plain: one deepDMD model through the grouped training
    # loop of ensembles (`ssprog.training.ensemble.fit_grouped`, K = 1); other models: Lightning
    loop: str = "lightning"


@dataclass
class VerifyConfig:
    """Verification of u* on the true ODE."""

    tol: float = 1e-9
    max_time: float = 1000.0
    true_grid: int = 41
    n_refine: int = 3
    # the true optimum's points: auto (grid for m <= 2, sobol above) | grid (true_grid^m) |
    # sobol (n_sobol scrambled Sobol points, a power of two, drawn with seed; SLSQP on the
    # implicit-function gradient of the true steady state from the n_refine best)
    design: str = "auto"
    n_sobol: int = 2048
    seed: int = 0  # the true optimum's own seed (not the job's: it is shared across seeds)
    n_random: int = 10
    # initial states that probe u* for other stable steady states (multistability; 0: none)
    n_initial_states: int = 8


@dataclass
class SweepInputConfig:
    """One input held at each of ``n`` values across its box (or at ``values``), the others
    programmed at each: the table ``sweep_input.csv`` and the figure ``sweep_input.png``."""

    input: str | None = None  # an input name (null: no sweep)
    n: int = 20
    values: list[float] | None = None  # explicit values (instead of n across the box)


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
    # the multistart's candidate points: auto (grid for m <= 2, sobol above) | grid (n_grid^m)
    # | sobol (n_sobol scrambled Sobol points, a power of two, drawn with the job's seed)
    starts: str = "auto"
    n_sobol: int = 1024
    max_spectral_radius: float = 1.0
    # mixed forms: rho(A(u)) <= 1 - stability_margin is a program constraint (null: off)
    stability_margin: float | None = 0.01
    newton_tol: float = 1e-10  # implicit steady states (sep_xu, full)
    newton_maxiter: int = 50
    # ensembles (model.ensemble > 1): u* maximises the members' mean objective (mean), the mean
    # less kappa standard deviations (lcb) or the worst member (worst); minimisation mirrored
    robust: str = "lcb"
    kappa: float = 1.0
    # u* is doubtful where the members' interval at u* is wider than trust_width of its mean
    # or fewer than trust_agree of the members find (about) the same u*
    trust_width: float = 0.05
    trust_agree: float = 0.6
    # a member that fails Assumption 2 (or is unstable): fail the run, or drop it and program
    # over the others (u* tagged doubtful, the refused members named); fail when none is left
    refused_members: str = "fail"
    # design requirements (`ssprog.programming.spec`); the defaults add none
    constraints: list[str] = field(default_factory=list)  # ["x4 <= 2"]: on the steady state
    input_cost: Any = None  # [w per input] or {input: w}: J - w.u (max), J + w.u (min)
    fixed_inputs: Any = None  # {input: value}: held there (a mapping; checked by validate)
    # the programmed input-output function: {input: u1, n: 20} (input null: off)
    sweep_input: SweepInputConfig = field(default_factory=SweepInputConfig)
    verify: VerifyConfig = field(default_factory=VerifyConfig)


@dataclass
class TrackingConfig:
    """MLflow store; null URI means sqlite:///<cwd>/mlflow.db (or $MLFLOW_TRACKING_URI)."""

    tracking_uri: str | None = None
    artifact_location: str | None = None
    experiment_name: str = "ssprog"
    run_name: str | None = None
    parent_run_id: str | None = None  # nest the run under this one (tag mlflow.parentRunId)
    log_model: bool = True
    checkpoint_every_n_epochs: int = 1  # copy last.ckpt to the run this often (0: at the end)
    figures: bool = True  # false: no figures drawn or logged (large sweeps; the numbers stay)


@dataclass
class SearchParamConfig:
    """One dimension of an Optuna search space, named by the override key it sets
    (``model.width``, or a config group such as ``optimizer``)."""

    type: str = "float"  # float | int | categorical
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: float | None = None
    choices: list[Any] | None = None


@dataclass
class SearchConfig:
    """An Optuna study over job overrides (``ssprog-search``); each trial is one MLflow child run.
    The study lives in ``storage`` (null: sqlite:///<cwd>/optuna.db), so a rerun resumes it."""

    study_name: str = MISSING
    storage: str | None = None
    n_trials: int = 20  # total over all resumes (COMPLETE + PRUNED trials)
    timeout_s: float | None = None
    metric: str = "val_final_multistep_rel_err"  # logged metric to optimise (or regret, ...)
    direction: str = "minimize"
    prune_on: str | None = "val_multistep_rel_err"  # per-epoch Lightning metric; null: no pruning
    sampler: Any = field(
        default_factory=lambda: {"_target_": "optuna.samplers.TPESampler", "seed": 0}
    )
    pruner: Any = field(
        default_factory=lambda: {
            "_target_": "optuna.pruners.MedianPruner",
            "n_startup_trials": 4,
            "n_warmup_steps": 2,
        }
    )
    overrides: list[str] = field(default_factory=list)  # fixed job overrides for every trial
    space: dict[str, SearchParamConfig] = field(default_factory=dict)


@dataclass
class LoopConfig:
    """The design-test-learn loop (``ssprog-loop``): rounds of one ensemble job each, with new
    experiments (constant inputs from ``system.x0``) appended to the training data between
    rounds; stops when the members' relative interval width at u* drops below ``tol``."""

    initial_trajectories: int = 10  # round 0's training trajectories (the dataset generator's)
    max_rounds: int = 5
    tol: float = 0.01  # stop when u_star_interval_rel_width < tol
    explore: int = 1  # extra experiments per round where the members disagree most
    explore_radius: float = 0.1  # explore within this fraction of each input's range of u*
    strategy: str = "program"  # program | random | sobol: where the new experiments go
    n_candidates: int = 256  # scrambled-Sobol candidate inputs scored by the members' spread
    # an experiment runs this many times the generator's n_steps samples (until it settles),
    # recorded as that many consecutive trajectories of n_steps samples
    experiment_segments: int = 1
    next: str | None = None  # CSV path: write the next design there and stop (measured data)
    n_val: int = 5  # fixed held-out trajectories, drawn once, never grown
    n_test: int = 20
    resume: str | None = None  # parent run id (default: found by the loop's config)


@dataclass
class ReportConfig:
    """How a sweep report (``ssprog -m ...``, ``ssprog-report``) ranks the children."""

    # the metric naming the best child; null: regret where the jobs verified u*, else
    # test_multistep_rel_err
    metric: str | None = None
    direction: str = "minimize"  # minimize | maximize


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
    resume: str | None = None  # MLflow run id: continue its training from checkpoints/last.ckpt
    search: Any = None  # ssprog-search only (SearchConfig)
    loop: Any = None  # ssprog-loop only (LoopConfig)
    report: ReportConfig = field(default_factory=ReportConfig)  # sweeps: the best child


def register() -> None:
    """Register every schema with Hydra's ConfigStore (the yaml files refer to them)."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(group="search", name="search_schema", node=SearchConfig)
    cs.store(group="loop", name="loop_schema", node=LoopConfig)
    cs.store(group="system", name="system_schema", node=SystemConfig)
    cs.store(group="system", name="sbml_schema", node=SBMLSystemConfig)
    cs.store(group="dataset", name="step_inputs_schema", node=StepInputsDatasetConfig)
    cs.store(group="dataset", name="ramp_inputs_schema", node=RampInputsDatasetConfig)
    cs.store(group="dataset", name="csv_schema", node=CsvDatasetConfig)
    cs.store(group="model", name="deepdmd_schema", node=DeepDMDConfig)
    cs.store(group="model", name="dmdc_schema", node=DMDcConfig)
    cs.store(group="model", name="edmdc_schema", node=EDMDcConfig)
    cs.store(group="optimizer", name="adam_schema", node=AdamConfig)
    cs.store(group="optimizer", name="adamw_schema", node=AdamWConfig)
    cs.store(group="scheduler", name="cosine_schema", node=CosineConfig)
    cs.store(group="scheduler", name="plateau_schema", node=PlateauConfig)
    cs.store(group="trainer", name="trainer_schema", node=TrainerConfig)
    cs.store(group="program", name="program_schema", node=ProgramConfig)
    cs.store(group="tracking", name="tracking_schema", node=TrackingConfig)
