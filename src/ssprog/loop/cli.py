"""The ``ssprog-loop`` console script: a Hydra app over the same config tree as ``ssprog``, with
the ``loop`` group selected (``loop=default`` unless the command line chooses another)."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from ssprog.conf import CONF_PATH
from ssprog.config.precheck import one_line
from ssprog.config.schema import register
from ssprog.quiet import quiet_third_party

register()


@hydra.main(version_base="1.3", config_path=CONF_PATH, config_name="config")
def _app(cfg: DictConfig) -> None:
    from ssprog.config.validate import ConfigError
    from ssprog.loop.run import run_loop

    quiet_third_party()
    try:
        result = run_loop(cfg)
    except (ConfigError, ConnectionError) as err:
        print(f"ssprog-loop: error: {one_line(err)}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt as err:
        print(
            f"ssprog-loop: interrupted ({err or 'Ctrl-C'}): run the same command again to "
            "continue the loop (finished rounds are kept)",
            file=sys.stderr,
        )
        raise SystemExit(130) from None
    last = result.rows[-1] if result.rows else None
    print(
        f"loop {result.parent}: {len(result.rows)} rounds, stop: {result.stop}"
        + (f"; last regret {last.regret:.4%}, interval width {last.width:.3%}" if last else "")
    )


def with_loop_group(argv: list[str]) -> list[str]:
    """``argv`` with ``loop=default`` first unless it already chooses the loop group."""
    chosen = any(a.lstrip("+~").split("=")[0] == "loop" for a in argv)
    return argv if chosen else ["loop=default", *argv]


def main() -> None:
    """Console entry point."""
    sys.argv = [sys.argv[0], *with_loop_group(sys.argv[1:])]
    _app()


if __name__ == "__main__":
    main()
