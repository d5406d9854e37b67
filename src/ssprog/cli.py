"""The ``ssprog`` console script: a Hydra app over the config tree in ``conf/`` (plus a
user's own folder given with ``--config-dir DIR``)."""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig

from ssprog.conf import CONF_DIR, CONF_PATH
from ssprog.config.precheck import first_error, one_line
from ssprog.config.schema import register
from ssprog.quiet import quiet_third_party

register()


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def _app(cfg: DictConfig) -> float:
    import mlflow

    from ssprog.config.validate import ConfigError
    from ssprog.pipeline import run_job
    from ssprog.sweeps.reuse import cache_from_env
    from ssprog.sweeps.tags import hydra_job_tags

    quiet_third_party()
    multirun = HydraConfig.get().mode == RunMode.MULTIRUN
    reuse = cache_from_env() if multirun else None  # sweeps over objectives: one fit per config
    try:
        return run_job(cfg, tags=hydra_job_tags(cfg), reuse=reuse)  # overrides: sweep reports
    except (ConfigError, ConnectionError) as err:
        print(f"ssprog: error: {one_line(err)}", file=sys.stderr)
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise  # an Exception: the sweep records this job as failed and runs the others
        raise SystemExit(2) from None
    except KeyboardInterrupt as err:  # Ctrl-C / SIGTERM: the run is KILLED, say how to go on
        run = mlflow.last_active_run()
        if run is not None and HydraConfig.get().mode != RunMode.MULTIRUN:
            how = (
                "run it again (an ensemble run is not resumed)"
                if cfg.model.get("ensemble", 1) > 1
                else f"continue it with the same overrides plus resume={run.info.run_id}"
            )
            print(
                f"ssprog: interrupted ({err or 'Ctrl-C'}): run {run.info.run_id} is KILLED; {how}",
                file=sys.stderr,
            )
            raise SystemExit(130) from None
        raise


def main() -> None:
    """Console entry point: every job is composed and validated first (one-line errors)."""
    problem = first_error(sys.argv[1:], CONF_DIR)
    if problem is not None:
        print(f"ssprog: error: {problem}", file=sys.stderr)
        raise SystemExit(2)
    _app()


if __name__ == "__main__":
    main()
