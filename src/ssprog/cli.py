"""The ``ssprog`` console script: a Hydra app over the config tree in ``conf/``."""

from __future__ import annotations

import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig

from ssprog.config.schema import register

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

register()


def one_line(err: BaseException) -> str:
    """A single-line description of a configuration error, naming the key when known."""
    seen = err
    while seen is not None:
        full_key = getattr(seen, "full_key", None)
        if full_key:
            return f"{full_key}: {str(seen).splitlines()[0]}"
        seen = seen.__cause__ or seen.__context__
    return " ".join(str(err).split())


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def _app(cfg: DictConfig) -> float:
    from ssprog.config.validate import ConfigError
    from ssprog.pipeline import run_job

    try:
        return run_job(cfg)
    except (ConfigError, ConnectionError) as err:
        print(f"ssprog: error: {one_line(err)}", file=sys.stderr)
        raise SystemExit(2) from None


def main() -> None:
    """Console entry point."""
    _app()


if __name__ == "__main__":
    main()
