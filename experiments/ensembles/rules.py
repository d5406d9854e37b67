"""Program the members of logged ensemble runs again under each robust rule (no retraining) and
verify every u* on the true ODE: which rule would have chosen well, seed by seed. Each run is
programmed with the config it logged (its experiment preset, ``program.refused_members``, ...).

    python experiments/ensembles/rules.py --tracking-uri sqlite:////tmp/ens/mlflow.db
        [--parent-name lcb-K5] [--all-parents] [--rules mean lcb:1 lcb:2 worst] [--out DIR]

A rule ``members:RULE[:KAPPA]`` (e.g. ``members:lcb:1``) does not solve the robust program: it
takes the member's own u* that scores best under RULE over all the members' predictions there
(its regret is that member's, as the job verified it).

Reads the children of the latest parent run of that name in experiment ``ensembles``
(written by ``run.py``; ``--all-parents``: of every such parent, e.g. one ``run.py`` per seed);
prints and writes ``rules.csv`` / ``rules.md``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import torch

from ssprog.comparison import job_config, job_members
from ssprog.config.validate import validate
from ssprog.optimum_cache import verify_job
from ssprog.programming.robust import aggregate
from ssprog.quiet import quiet_third_party
from ssprog.stages.ensemble import program_ensemble
from ssprog.stages.program import ProgramSettings
from ssprog.stages.verify import VerifySettings


def children(uri: str, parent_name: str, every: bool = False) -> list[mlflow.entities.Run]:
    """The finished children (with a regret) of the latest parent run ``parent_name`` (of
    every parent of that name with ``every``)."""
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name("ensembles").experiment_id
    parents = client.search_runs(
        [exp], f"tags.mlflow.runName = '{parent_name}'", order_by=["attributes.start_time DESC"]
    )
    runs = [
        r
        for p in (parents if every else parents[:1])
        for r in client.search_runs([exp], f"tags.mlflow.parentRunId = '{p.info.run_id}'")
    ]
    return [r for r in runs if r.info.status == "FINISHED" and "regret" in r.data.metrics]


def regret_under(rule: str, kappa: float, models, cfg, v) -> dict:
    """u* of ``rule`` over the members and its true regret."""
    settings_p = ProgramSettings.from_mapping(cfg.program, cfg.seed)  # as the job did
    programmed = program_ensemble(models, v.system, v.objective, settings_p, rule, kappa)
    settings = VerifySettings.from_mapping({**cfg.program.verify, "n_random": 0})
    verified = verify_job(cfg, v.system, v.objective, programmed, settings)
    return {"u_star": [round(float(u), 4) for u in programmed.u_star], "regret": verified.regret}


def regret_among_members(rule: str, kappa: float, models, cfg, v, run) -> dict:
    """The member's own u* that scores best under ``rule`` over every member's predicted
    objective there, and that member's verified regret (``member<k>_regret`` of the run)."""
    settings_p = ProgramSettings.from_mapping(cfg.program, cfg.seed)
    programmed = program_ensemble(models, v.system, v.objective, settings_p, "mean", 1.0)
    robust, ens = programmed.robust, programmed.ss_map.ensemble  # the programmed members
    J = torch.as_tensor(v.objective.value(ens.numpy(robust.member_u_star)))  # (members, cands)
    score = aggregate(J, rule, kappa, v.objective.sense)
    best = int(score.argmax() if v.objective.sense == "max" else score.argmin())
    u = robust.member_u_star[best]
    regret = run.data.metrics[f"member{robust.members[best]}_regret"]
    return {"u_star": [round(float(x), 4) for x in np.asarray(u)], "regret": regret}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tracking-uri", required=True)
    ap.add_argument("--parent-name", default="lcb-K5")
    ap.add_argument("--all-parents", action="store_true")
    ap.add_argument("--rules", nargs="+", default=["mean", "lcb:1", "lcb:2", "worst"])
    ap.add_argument("--out", default="ensembles_out")
    args = ap.parse_args()
    quiet_third_party()  # one download bar per member otherwise
    rows = []
    for run in children(args.tracking_uri, args.parent_name, args.all_parents):
        cfg = job_config(args.tracking_uri, run.info.run_id)  # the run's own settings
        seed = cfg.seed
        v = validate(cfg)
        models = job_members(args.tracking_uri, run)
        for spec in args.rules:
            among = spec.startswith("members:")
            rule, _, kappa = spec.removeprefix("members:").partition(":")
            if among:
                res = regret_among_members(rule, float(kappa or 1.0), models, cfg, v, run)
            else:
                res = regret_under(rule, float(kappa or 1.0), models, cfg, v)
            rows.append({"seed": seed, "rule": spec, **res})
    df = pd.DataFrame(rows).sort_values(["rule", "seed"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "rules.csv", index=False)
    (out / "rules.md").write_text(df.to_markdown(index=False))
    print(df.to_string(index=False))
    print(df.groupby("rule")["regret"].agg(["max", "median", "mean"]).to_string())


if __name__ == "__main__":
    main()
