"""Numbers and tables for people: the statistics as a reviewer reads them (APA style).

Pure formatting of the plain dicts of `stats` and `lmm`; no statistics are computed here.

- p: "< .001", else three decimals without the leading zero (".034"), never rounded across
  alpha (0.04996 is ".04996", not ".050"); "> .999" rather than "1.000".
- F, t: two decimals; ε, Mauchly's W, partial η², Kendall's W (bounded by 1): two decimals
  without the leading zero.
- Estimates (differences, SEs, intervals) keep three significant digits of their SE, so float
  noise prints as "0.000", never "-2.776e-17"; no negative zero ("-0.00").
- Significance marks at the APA thresholds: *** p < .001, ** p < .01, * p < .05, else "n.s.".
- A missing or non-finite number is "–", never "nan".
"""

from __future__ import annotations

import math

from hsastudy.analysis.thresholds import ALPHA

DASH = "–"
MAX_DECIMALS = 6


def _finite(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def fixed(x, decimals: int = 2) -> str:
    """x with a fixed number of decimals; no negative zero; "–" when missing or not finite."""
    if not _finite(x):
        return DASH
    text = f"{x:.{decimals}f}"
    return text.lstrip("-") if float(text) == 0 else text


def unit(x, decimals: int = 2) -> str:
    """A value bounded by 1 (ε, W, η²) without its leading zero: ".71", "1.00", "–"."""
    text = fixed(x, decimals)
    return text.replace("0.", ".", 1) if text.startswith(("0.", "-0.")) else text


def decimals_for(scale, significant: int = 3) -> int:
    """Decimals that show `significant` significant digits of scale (0 to 6)."""
    if not _finite(scale) or scale == 0:
        return 2
    return min(MAX_DECIMALS, max(0, significant - 1 - math.floor(math.log10(abs(scale)))))


def like(x, scale) -> str:
    """x at the precision of scale (an estimate at three significant digits of its SE)."""
    return fixed(x, decimals_for(scale))


def sig3(x) -> str:
    """Three significant digits in plain notation (a variance, a mean); "0" for zero."""
    if _finite(x) and x == 0:
        return "0"
    if _finite(x) and abs(x) < 10.0**-MAX_DECIMALS:
        return f"{x:.2e}"  # smaller than any plain notation shows; never "e+00"
    return like(x, x)


def p_value(p, alpha: float = ALPHA) -> str:
    """A p value for people: "< .001", ".034", "> .999", "–"."""
    if not _finite(p):
        return DASH
    if p < 0.001:
        return "< .001"
    for decimals in range(3, MAX_DECIMALS + 1):
        text = f"{p:.{decimals}f}"
        if (float(text) < alpha) == (p < alpha):
            break
    if float(text) >= 1:
        return "> .999"
    return text[1:]  # "0.034" -> ".034"


def p_text(p, alpha: float = ALPHA) -> str:
    """'p = .034' or 'p < .001' (for prose)."""
    text = p_value(p, alpha)
    return f"p {text}" if text[0] in "<>" else f"p = {text}"


def stars(p, alpha: float = ALPHA) -> str:
    """The APA significance mark: "***" p < .001, "**" p < .01, "*" p < alpha, else "n.s."."""
    if not _finite(p):
        return DASH
    if p >= alpha:
        return "n.s."
    return "***" if p < 0.001 else "**" if p < 0.01 else "*"


def f_text(a: dict) -> str:
    """'F(3, 27) = 6.79' of an rANOVA or mixed-model result (fractional df2 at one decimal)."""
    df2 = a["df2"] if isinstance(a["df2"], int) else fixed(a["df2"], 1)
    return f"F({a['df1']}, {df2}) = {fixed(a['F'])}"


def omnibus_text(a: dict) -> str:
    """The rANOVA in one line, with its correction: 'F(3, 27) = 6.79, p = .001; ε = .71,
    p (Greenhouse-Geisser) = .004; partial η² = .43'."""
    text = f"{f_text(a)}, {p_text(a['p'])}"
    if a.get("p_omnibus") is not None and a["df1"] > 1:
        text += f"; ε = {unit(a['eps_gg'])}, p ({a['correction']}) {p_text(a['p_omnibus'])[2:]}"
    return f"{text}; partial η² = {unit(a['np2'])}"


def used_text(a: dict) -> str:
    """'n = 10 (dropped: S03, S07)'."""
    dropped = ", ".join(d["subject"] for d in a.get("dropped", []))
    return f"n = {a['n_subjects']}" + (f" (dropped: {dropped})" if dropped else "")


# ---- Markdown and LaTeX tables ---------------------------------------------------------------
def _row(cells) -> str:
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"


def md_table(head: list[str], rows: list[list]) -> list[str]:
    return [_row(head), "|" + "---|" * len(head), *(_row(r) for r in rows)]


def _untestable(r: dict) -> str:
    return r.get("error", "not testable")


def omnibus_rows(results: dict[str, dict], labels: dict | None = None) -> list[list[str]]:
    """One row per measure: F, p, ε, corrected p, Mauchly, η², n, the decision."""
    rows = []
    for key, r in results.items():
        name = (labels or {}).get(key, key)
        if "anova" not in r:
            rows.append([name, _untestable(r), *[DASH] * 7])
            continue
        a = r["anova"]
        rows.append(
            [
                name,
                f_text(a),
                p_value(a["p"]),
                unit(a["eps_gg"]),
                p_value(a["p_omnibus"]),
                f"{unit(a['W'])} ({p_value(a['p_spher'])})",
                unit(a["np2"]),
                used_text(a)[4:],
                stars(a["p_omnibus"]),
            ]
        )
    return rows


OMNIBUS_HEAD = [
    "measure",
    "F(df1, df2)",
    "p",
    "ε (GG)",
    "p (GG)",
    "Mauchly W (p)",
    "partial η²",
    "n",
    "omnibus",
]
PAIRS_HEAD = ["measure", "pair", "difference", "SE", "df", "p (Tukey)", "95 % CI", ""]


def pair_rows(name: str, r: dict) -> list[list[str]]:
    """The Tukey pairs of one measure; the mark only where the pair is `significant`."""
    rows = []
    for t in r.get("posthoc", []):
        se = t["se"]
        mark = (
            stars(t["p"])
            if t["significant"]
            else ("exploratory" if r.get("exploratory") else "n.s.")
        )
        ci = f"[{like(t['ci_low'], se)}, {like(t['ci_high'], se)}]"
        rows.append(
            [
                name,
                f"{t['a']} − {t['b']}",
                like(t["diff"], se),
                sig3(se),
                t["df"],
                p_value(t["p"]),
                ci,
                mark,
            ]
        )
    return rows


def markdown(
    results: dict[str, dict], labels: dict | None = None, exploratory: bool = False
) -> str:
    """The rANOVA table, then the Tukey pairs of every measure whose corrected omnibus is
    significant (and, with exploratory, the others' pairs, marked so)."""
    lines = md_table(OMNIBUS_HEAD, omnibus_rows(results, labels))
    lines += [
        "",
        "The omnibus decision is the Greenhouse-Geisser-corrected p (for two conditions "
        "the uncorrected p). Marks: *** p < .001, ** p < .01, * p < .05.",
        "",
    ]
    confirmed = [(k, r) for k, r in results.items() if r.get("significant")]
    others = [(k, r) for k, r in results.items() if r.get("exploratory")]
    if confirmed:
        lines += [
            "Tukey pairs (repeated-measures, as MATLAB multcompare) of the measures whose "
            "corrected omnibus is significant:",
            "",
        ]
        rows = [row for k, r in confirmed for row in pair_rows((labels or {}).get(k, k), r)]
        lines += [*md_table(PAIRS_HEAD, rows), ""]
    else:
        lines += ["No measure's corrected omnibus is significant: no pair is tested.", ""]
    if exploratory and others:
        lines += ["Exploratory pairs (the corrected omnibus is not significant; not evidence):", ""]
        rows = [row for k, r in others for row in pair_rows((labels or {}).get(k, k), r)]
        lines += [*md_table(PAIRS_HEAD, rows), ""]
    return "\n".join(lines).rstrip() + "\n"


TEX_ESCAPES = {
    "\\": "\\textbackslash{}",
    "&": "\\&",
    "%": "\\%",
    "$": "\\$",
    "#": "\\#",
    "_": "\\_",
    "{": "\\{",
    "}": "\\}",
    "~": "\\textasciitilde{}",
    "^": "\\textasciicircum{}",
}


def tex(s: str) -> str:
    """Text escaped for LaTeX."""
    return "".join(TEX_ESCAPES.get(ch, ch) for ch in s)


def _tex_p(p) -> str:
    text = p_value(p)
    return f"${text}$" if text != DASH else DASH


def latex(results: dict[str, dict], labels: dict | None = None) -> str:
    """The rANOVA table as a booktabs tabular."""
    rows = []
    for key, r in results.items():
        name = tex((labels or {}).get(key, key))
        if "anova" not in r:
            rows.append(f"{name} & \\multicolumn{{6}}{{l}}{{{tex(_untestable(r))}}} \\\\")
            continue
        a = r["anova"]
        rows.append(
            f"{name} & ${f_text(a)}$ & {_tex_p(a['p'])} & {unit(a['eps_gg'])} & "
            f"{_tex_p(a['p_omnibus'])} & {unit(a['np2'])} & {a['n_subjects']} \\\\"
        )
    return (
        "\\begin{tabular}{lllllll}\n\\toprule\nMeasure & $F$ & $p$ & $\\varepsilon_{GG}$ & "
        "$p_{GG}$ & $\\eta^2_p$ & $n$ \\\\\n\\midrule\n" + "\n".join(rows) + "\n\\bottomrule\n"
        "\\end{tabular}\n"
    )


def lmm_significant(r: dict, alpha: float = ALPHA) -> bool:
    """A mixed model's omnibus F is significant: only then are its pairs called significant."""
    return "lmm" in r and _finite(r["lmm"]["p"]) and r["lmm"]["p"] < alpha


def lmm_markdown(results: dict[str, dict], labels: dict | None = None) -> str:
    """The mixed models (`lmm.fit`): F with Satterthwaite df, variance components, who was
    used; then the Tukey-adjusted pairs (marked only where the model's F is significant)."""
    head = [
        "measure",
        "F(df1, df2)",
        "p",
        "var participant",
        "var residual",
        "participants",
        "trials",
    ]
    rows = []
    for key, r in results.items():
        name = (labels or {}).get(key, key)
        if "lmm" not in r:
            rows.append([name, _untestable(r), *[DASH] * 5])
            continue
        m = r["lmm"]
        rows.append(
            [
                name,
                f_text(m),
                p_value(m["p"]),
                sig3(m["var_subject"]),
                sig3(m["var_residual"]),
                m["n_subjects"],
                m["n_obs"],
            ]
        )
    lines = md_table(head, rows)
    lines += [
        "",
        "Mixed model, pairwise contrasts (Satterthwaite df, Tukey-adjusted p; marked "
        "only where the model's F is significant):",
        "",
    ]
    pairs = []
    for key, r in results.items():
        name = (labels or {}).get(key, key)
        confirmed = lmm_significant(r)
        for t in r.get("posthoc", []):
            se = t["se"]
            mark = (
                stars(t["p"])
                if confirmed and t["p"] < ALPHA
                else ("n.s." if confirmed else "exploratory")
            )
            pairs.append(
                [
                    name,
                    f"{t['a']} − {t['b']}",
                    like(t["diff"], se),
                    sig3(se),
                    fixed(t["df"], 1),
                    fixed(t["t"]),
                    p_value(t["p"]),
                    mark,
                ]
            )
    lines += md_table(["measure", "pair", "estimate", "SE", "df", "t", "p", ""], pairs)
    return "\n".join(lines) + "\n"


def lmm_latex(results: dict[str, dict], labels: dict | None = None) -> str:
    rows = []
    for key, r in results.items():
        name = tex((labels or {}).get(key, key))
        if "lmm" not in r:
            rows.append(f"{name} & \\multicolumn{{4}}{{l}}{{{tex(_untestable(r))}}} \\\\")
            continue
        m = r["lmm"]
        rows.append(
            f"{name} & ${f_text(m)}$ & {_tex_p(m['p'])} & {m['n_subjects']} & {m['n_obs']} \\\\"
        )
    return (
        "\\begin{tabular}{lllll}\n\\toprule\nMeasure & $F$ (Satterthwaite) & $p$ & "
        "participants & trials \\\\\n\\midrule\n" + "\n".join(rows) + "\n\\bottomrule\n"
        "\\end{tabular}\n"
    )


def side_by_side(ranova: dict[str, dict], lmm_results: dict[str, dict], labels=None) -> str:
    """The listwise rANOVA beside the trial-level mixed model, with whom each one used."""
    rows = []
    for key, r in ranova.items():
        name = (labels or {}).get(key, key)
        if "anova" in r:
            a = r["anova"]
            left = f"{f_text(a)}, {p_text(a['p'])} ({a['correction']}: {p_value(a['p_omnibus'])})"
            used = used_text(a)[4:]
        else:
            left, used = _untestable(r), DASH
        m = lmm_results.get(key, {})
        if "lmm" in m:
            x = m["lmm"]
            right, used_m = (
                f"{f_text(x)}, {p_text(x['p'])}",
                f"{x['n_subjects']}, {x['n_obs']} trials",
            )
        else:
            right, used_m = m.get("error", "not fitted"), DASH
        rows.append([name, left, used, right, used_m])
    head = [
        "measure",
        "rANOVA (listwise)",
        "participants used",
        "mixed model (every trial)",
        "participants, trials used",
    ]
    return "\n".join(md_table(head, rows)) + "\n"
