"""Paper Fig. 3: combinatorial promoter, targets x6 and x10, inputs in (0.01, 1).

    python experiments/paper/fig3.py [--tracking-uri URI] [--retrain] [hydra overrides...]

Trains the promoter job (conf/experiment/promoter.yaml: corrected dx10, ramp-input data,
bounded training time) as run ``paper-promoter-x6`` unless it exists, programs the same model
for x10, verifies both u* on the true ODE (steady states solved on the conservation class of
x0) and draws the targets over 1000 samples from x0 (25000 time units at the preset's
dt = 25).
"""

from __future__ import annotations

from targets import two_target_figure

if __name__ == "__main__":
    two_target_figure(
        __doc__.splitlines()[0],
        "paper-promoter-x6",
        ["experiment=promoter"],
        ("x6", "x10"),
        n_steps=1000,
        figure="fig3_promoter_targets.png",
    )
