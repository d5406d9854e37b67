"""The current code against an earlier commit on the same job, in one run: each job in a fresh
folder with its own store, in the order A B B A per round (cancels a linear drift of the
machine's speed), then the summed wall times and their ratio.

    python benchmarks/side_by_side.py --baseline COMMIT [--rounds 1] [--new OVR ...] \
        [--old OVR ...] [OVERRIDE ...]

OVERRIDEs go to both; ``--new`` / ``--old`` only to the current code / the baseline (keys one
of them does not know). The baseline's ``src/`` is extracted with ``git archive`` into a
temporary folder and put first on PYTHONPATH; the current code is the working tree's ``src/``
(``--current PATH``: another copy, e.g. a snapshot that edits in progress do not change).
"""

from __future__ import annotations

import argparse
import subprocess
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

from default_run import KEYS, run_once

ROOT = Path(__file__).resolve().parents[1]


def extract(commit: str, dest: Path) -> Path:
    """The ``src/`` tree of ``commit`` under ``dest`` (with the top-level ``conf/`` that
    ``src/ssprog/conf`` links to, where the commit has one)."""
    has_conf = subprocess.run(
        ["git", "cat-file", "-e", f"{commit}:conf"], cwd=ROOT, capture_output=True
    ).returncode
    paths = ["src"] + (["conf"] if has_conf == 0 else [])
    blob = subprocess.run(
        ["git", "archive", commit, *paths], cwd=ROOT, capture_output=True, check=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(blob)) as tar:
        tar.extractall(dest, filter="data")
    return dest / "src"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="a commit, tag or branch")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--new", nargs="*", default=[], help="overrides for the current code")
    parser.add_argument("--old", nargs="*", default=[], help="overrides for the baseline")
    parser.add_argument("--current", type=Path, default=ROOT / "src", help="the current src/")
    args, common = parser.parse_known_args()
    with tempfile.TemporaryDirectory() as tmp:
        old_src = extract(args.baseline, Path(tmp))
        sides = {
            "baseline": (old_src, [*common, *args.old]),
            "current": (args.current, [*common, *args.new]),
        }
        order = ["baseline", "current", "current", "baseline"] * args.rounds
        walls: dict[str, list[float]] = {"baseline": [], "current": []}
        for name in order:
            src, overrides = sides[name]
            wall, m = run_once(overrides, src)
            walls[name].append(wall)
            shown = " ".join(f"{k}={m[k]:.4g}" for k in KEYS if k in m)
            print(f"{name:8s} wall_s={wall:.1f} {shown}  ({' '.join(overrides)})", flush=True)
    old, new = sum(walls["baseline"]), sum(walls["current"])
    print(f"baseline {args.baseline}: {old:.1f} s over {len(walls['baseline'])} jobs")
    print(f"current: {new:.1f} s over {len(walls['current'])} jobs")
    print(f"speedup (baseline / current): {old / new:.2f}x")


if __name__ == "__main__":
    main()
