"""How a synthetic participant answers the questionnaires: a documented model, clearly synthetic.

Answers derive from what happened in the participant's own trials of each condition, plus
per-answer noise (sd NOISE points, clipped to 0-100):

- crash rate f (crashes / trials), mismatch m = the condition's mean disagreement scaled to
  [0, 1] by the participant's largest, contact c = T_collision scaled the same way,
  difficulty D = 0.6 f + 0.2 c + 0.2 m, haptic h = 1 where the stylus felt the filter.
- TLX: mental 25 + 50 D; physical 20 + 10 h; temporal 40; performance (0 = perfect)
  15 + 60 f; effort 30 + 40 D; frustration 20 + 50 f + 20 m.
- Post-condition: Q1 85 − 60 D; Q2 80 − 40 f − 20 m; Q3 80 − 50 f; Q4 85 − 45 m;
  Q5 80 − 40 D − 15 m + 10 h; Q6 45 + 30 (1 − f) + noise where the stylus felt the filter,
  otherwise no answer ("did not feel any").
- Rankings (best first) by a utility per criterion: favourite −D − 0.5 m + 0.2 h;
  awareness 0.6 h − D; immersion 0.6 h − 0.3 m; quickest mean V_avg; safest −f − 0.3 c;
  each with noise of sd 0.1.
"""

from __future__ import annotations

import numpy as np

from hsastudy.study.surveys import RANK_CRITERIA, TLX_SCALES

NOISE = 8.0


def _clip(v: float) -> int:
    return int(np.clip(round(v), 0, 100))


def answer_surveys(
    per_condition: dict[str, dict], haptic: dict[str, bool], rng: np.random.Generator
) -> dict:
    """per_condition: condition -> {"crash_rate", "disagreement", "t_collision", "v_avg"}.

    Returns {"tlx": {cond: {...}}, "post": {cond: {...}}, "rank": {criterion: [best..worst]}}.
    """
    conds = list(per_condition)
    dmax = max((per_condition[c]["disagreement"] for c in conds), default=1.0) or 1.0
    cmax = max((per_condition[c]["t_collision"] for c in conds), default=1.0) or 1.0
    lat = {}
    for c in conds:
        s = per_condition[c]
        f, m, k = s["crash_rate"], s["disagreement"] / dmax, s["t_collision"] / cmax
        lat[c] = {
            "f": f,
            "m": m,
            "c": k,
            "D": 0.6 * f + 0.2 * k + 0.2 * m,
            "h": 1.0 if haptic[c] else 0.0,
            "v": s["v_avg"],
        }

    def noisy(x):
        return _clip(x + rng.normal(0, NOISE))

    tlx: dict[str, dict[str, int]] = {}
    post: dict[str, dict[str, int | None]] = {}
    utility: dict[str, dict[str, float]] = {crit: {} for crit in RANK_CRITERIA}
    for c in conds:
        L = lat[c]
        tlx[c] = dict(
            zip(
                TLX_SCALES,
                [
                    noisy(25 + 50 * L["D"]),
                    noisy(20 + 10 * L["h"]),
                    noisy(40),
                    noisy(15 + 60 * L["f"]),
                    noisy(30 + 40 * L["D"]),
                    noisy(20 + 50 * L["f"] + 20 * L["m"]),
                ],
                strict=True,
            )
        )
        post[c] = {
            "q1": noisy(85 - 60 * L["D"]),
            "q2": noisy(80 - 40 * L["f"] - 20 * L["m"]),
            "q3": noisy(80 - 50 * L["f"]),
            "q4": noisy(85 - 45 * L["m"]),
            "q5": noisy(80 - 40 * L["D"] - 15 * L["m"] + 10 * L["h"]),
            "q6": noisy(45 + 30 * (1 - L["f"])) if haptic[c] else None,
        }
        v = L["v"] if np.isfinite(L["v"]) else 0.0
        for crit, u in (
            ("favourite", -L["D"] - 0.5 * L["m"] + 0.2 * L["h"]),
            ("awareness", 0.6 * L["h"] - L["D"]),
            ("immersion", 0.6 * L["h"] - 0.3 * L["m"]),
            ("quickest", v),
            ("safest", -L["f"] - 0.3 * L["c"]),
        ):
            utility[crit][c] = u + rng.normal(0, 0.1)
    rank = {crit: sorted(conds, key=u.__getitem__, reverse=True) for crit, u in utility.items()}
    return {"tlx": tlx, "post": post, "rank": rank}
