"""The trial-level tables the mixed-model tests compare with R (run once; the CSVs are kept).

python tests/data/lmm/make_tables.py   # writes the *.csv beside it
Rscript tests/data/lmm/lmm_reference.R  # writes reference.json from them (lme4, lmerTest,
                                        # emmeans: Debian's r-cran-lmertest r-cran-emmeans)
"""

from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent


def unbalanced(seed: int, levels, n_subjects: int, missing: dict, shifts) -> pd.DataFrame:
    """Subjects with a random intercept, 1 to 4 trials per cell, some cells empty."""
    rng = np.random.default_rng(seed)
    rows = []
    for s in range(1, n_subjects + 1):
        pid = f"P{s:02d}"
        b = rng.normal(0, 0.6)
        for lv, shift in zip(levels, shifts, strict=True):
            if lv in missing.get(pid, ()):
                continue
            for _ in range(int(rng.integers(1, 5))):
                rows.append({"participant": pid, "condition": lv,
                             "y": round(2.0 + shift + b + rng.normal(0, 0.4), 6)})  # fmt: skip
    return pd.DataFrame(rows)


def main() -> None:
    four = ["NA", "HSC", "SA", "HSA"]
    unbalanced(1, four, 12, {"P03": ("NA",), "P08": ("NA", "HSC")}, (0.0, 0.1, -0.3, -0.2)).to_csv(
        HERE / "unbalanced_four.csv", index=False
    )
    unbalanced(2, ["A", "B", "C"], 9, {"P02": ("C",)}, (0.0, 0.5, 0.2)).to_csv(
        HERE / "three_levels.csv", index=False
    )
    unbalanced(3, four, 10, {}, (0.0, 0.0, 0.05, -0.05)).to_csv(HERE / "no_effect.csv", index=False)


if __name__ == "__main__":
    main()
