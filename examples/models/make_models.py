"""Write the SBML files of this folder from their Antimony sources (``*.ant`` -> ``*.xml``).

Run from anywhere: ``python examples/models/make_models.py``. The SBML (level 3 version 2) is
what ``antimony`` writes for the main module of each source; ``tests/test_sbml.py`` checks that
the files reproduce the built-in systems.
"""

from __future__ import annotations

from pathlib import Path

from ssprog.systems.sbml import antimony_to_sbml

HERE = Path(__file__).resolve().parent


def main() -> None:
    for source in sorted(HERE.glob("*.ant")):
        target = source.with_suffix(".xml")
        target.write_text(antimony_to_sbml(source.read_text(), str(source)))
        print(f"wrote {target}")


if __name__ == "__main__":
    main()
