"""Numbers for people: APA-style p values, marks, no float noise, no nan, no e+00."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hsastudy.analysis import formatting as fm


@pytest.mark.parametrize(
    ("p", "text"),
    [
        (0.0, "< .001"),
        (0.00099, "< .001"),
        (0.001, ".001"),
        (0.0342, ".034"),
        (0.04996, ".04996"),  # ".050" would contradict its own "*"
        (0.05, ".050"),
        (0.0674, ".067"),
        (0.99996, "> .999"),
        (1.0, "> .999"),
        (float("nan"), "–"),
        (None, "–"),
    ],
)
def test_p_values_read_as_apa(p, text):
    assert fm.p_value(p) == text


@pytest.mark.parametrize(
    ("p", "mark"),
    [
        (0.0009, "***"),
        (0.001, "**"),
        (0.0099, "**"),
        (0.01, "*"),
        (0.0499, "*"),
        (0.05, "n.s."),
        (0.5, "n.s."),
        (float("nan"), "–"),
    ],
)
def test_marks_at_the_apa_thresholds(p, mark):
    assert fm.stars(p) == mark


@given(st.floats(min_value=0.0, max_value=1.0))
def test_a_shown_p_is_on_the_side_of_alpha_its_mark_says(p):
    text = fm.p_value(p)
    assert "e" not in text and "nan" not in text and not text.startswith("0")
    shown = 0.0 if text == "< .001" else 1.0 if text == "> .999" else float(text)
    assert (shown < 0.05) == (p < 0.05) == (fm.stars(p) != "n.s.")


def test_float_noise_prints_as_zero():
    """The issue's estimate "-2.776e-17 ... t -0.000": shown at the precision of its SE."""
    assert fm.like(-2.776e-17, 0.0123) == "0.0000"
    assert fm.fixed(-0.0004, 3) == "0.000" and fm.fixed(-0.0004, 4) == "-0.0004"
    assert fm.like(1.23456, 0.0123) == "1.2346" and fm.like(12.345, 4.2) == "12.35"
    assert fm.unit(0.7123) == ".71" and fm.unit(1.0) == "1.00" and fm.unit(float("inf")) == "–"
    assert fm.sig3(0.0) == "0" and fm.sig3(0.012345) == "0.0123" and fm.sig3(3e-9) == "3.00e-09"


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(min_value=1e-6, max_value=1e6))
def test_estimates_never_show_exponents_or_negative_zero(x, scale):
    text = fm.like(x, scale)
    assert "e" not in text and "nan" not in text and "inf" not in text
    assert not (text.startswith("-") and float(text) == 0)


def _anova(**over):
    a = {
        "F": 6.7912,
        "df1": 3,
        "df2": 27,
        "p": 0.001474,
        "p_gg": 0.0063,
        "p_omnibus": 0.0063,
        "correction": "Greenhouse-Geisser",
        "eps_gg": 0.7123,
        "eps_hf": 0.8,
        "W": 0.41,
        "p_spher": 0.12,
        "np2": 0.43,
        "n_subjects": 10,
        "dropped": [{"subject": "S03", "reason": "no successful trial in NA"}],
    }
    return a | over


def test_tables_have_no_nan_and_no_exponent():
    pair = {
        "a": "NA",
        "b": "HSC",
        "diff": -2.776e-17,
        "se": 0.0123,
        "df": 9,
        "p": 1e-9,
        "ci_low": -0.04,
        "ci_high": 0.04,
        "significant": True,
    }
    results = {
        "v_avg_mps": {
            "anova": _anova(),
            "significant": True,
            "posthoc": [pair],
            "exploratory": False,
        },
        "q4": {
            "anova": _anova(p=0.005, p_omnibus=0.067, W=float("nan"), p_spher=float("nan")),
            "significant": False,
            "posthoc": [pair | {"significant": False}],
            "exploratory": True,
        },
        "t_collision_s": {"error": "not testable: zero variance (every value is 0)"},
    }
    md = fm.markdown(results, {"v_avg_mps": "V_avg (m/s)"}, exploratory=True)
    tex = fm.latex(results)
    for text in (md, tex):
        assert "nan" not in text.lower() and "e+00" not in text and "e-17" not in text
    assert "| V_avg (m/s) | F(3, 27) = 6.79 | .001 | .71 | .006 |" in md
    assert "10 (dropped: S03)" in md
    assert (
        "| V_avg (m/s) | NA − HSC | 0.0000 | 0.0123 | 9 | < .001 | [-0.0400, 0.0400] | *** |" in md
    )
    assert (
        "| q4 | NA − HSC | 0.0000 | 0.0123 | 9 | < .001 | [-0.0400, 0.0400] | exploratory |" in md
    )
    assert "not testable: zero variance" in md and "t\\_collision\\_s" in tex
    assert fm.omnibus_text(_anova()) == (
        "F(3, 27) = 6.79, p = .001; ε = .71, p (Greenhouse-Geisser) = .006; partial η² = .43"
    )


def test_latex_escapes_what_latex_treats_specially():
    assert fm.tex("a_b & 50 % #1 {x} ~ ^ \\") == (
        "a\\_b \\& 50 \\% \\#1 \\{x\\} \\textasciitilde{} \\textasciicircum{} \\textbackslash{}"
    )
