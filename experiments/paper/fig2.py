"""Paper Fig. 2: IFFL, targets x0 and x3: the target over time under u* and random inputs.

    python experiments/paper/fig2.py [--tracking-uri URI] [--retrain] [hydra overrides...]

Reuses the model of run ``paper-iffl-x3`` (trains it through the pipeline if missing), programs
it for x3 (in the pipeline run) and for x0 (a run tagged model_from_run), inputs in (0, 10).
"""

from __future__ import annotations

from targets import two_target_figure

if __name__ == "__main__":
    two_target_figure(
        __doc__.splitlines()[0],
        "paper-iffl-x3",
        [],
        ("x3", "x0"),
        n_steps=150,
        figure="fig2_iffl_targets.png",
        panels=("x0", "x3"),
    )
