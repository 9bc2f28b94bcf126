"""The report's hygiene — strict JSON, wording without "at most 0", "None" or "∅", the design notes'
float sum, Proposition 4's legend and SVG text."""

from __future__ import annotations

import json
import math
import re
from fractions import Fraction
from xml.etree import ElementTree

import numpy as np
import pytest
import sympy as sp
from _paths import REPO_ROOT

from clhf_exact.claims import proposition_4, section_6_1
from clhf_exact.claims.appendix_a import fails_for
from clhf_exact.claims.base import CheckConfig, ClaimResult
from clhf_exact.claims.report import results_json, write_report
from clhf_exact.figures import FigureOptions, figure_style, pyplot, save_figure

ROOT = REPO_ROOT


def _strict(text: str):
    def refuse(constant):
        raise ValueError(f"bare {constant} in strict JSON")

    return json.loads(text, parse_constant=refuse)


def test_results_json_is_strict_json_with_non_finite_numbers_as_null(tmp_path):
    numbers = {
        "nan": float("nan"),
        "inf": float("inf"),
        "minus_inf": -math.inf,
        "numpy_nan": np.float64("nan"),
        "array": np.array([1.0, np.nan]),
        "integer": np.int64(3),
        "nested": [{"x": float("nan")}, (1, 2.5)],
        "fraction": Fraction(1, 3),
    }
    results = [ClaimResult("Theorem 2", "stated", "confirmed", "ok", numbers=numbers)]
    _, data = write_report(results, CheckConfig(out_dir=tmp_path))
    content = _strict(data.read_text())
    written = content["claims"][0]["numbers"]
    assert written["nan"] is None and written["inf"] is None and written["minus_inf"] is None
    assert written["numpy_nan"] is None and written["array"] == [1.0, None] and written["integer"] == 3
    assert written["nested"] == [{"x": None}, [1, 2.5]] and written["fraction"] == "1/3"
    with pytest.raises(ValueError, match="bare NaN"):
        _strict(json.dumps({"x": float("nan")}))  # the parser is strict: the old output fails it
    assert _strict(results_json({"x": float("nan")})) == {"x": None}


def test_section_6_1_wording_has_no_at_most_0_and_no_none():
    assert section_6_1._optimal_violation_text(0.0) == (
        "no reward-optimal policy ever violates (probability exactly 0 in every case)"
    )
    assert "at most 0.012" in section_6_1._optimal_violation_text(0.0123)
    grid = [k / 10 for k in range(2, 11)]
    assert section_6_1._danger_cost_text(None, grid) == "no danger cost on the grid 0.2, 0.3, …, 1 binds"
    assert (
        section_6_1._danger_cost_text(0.5, grid) == "the first danger cost on the grid 0.2, 0.3, …, 1 that binds is 0.5"
    )


def test_fails_for_an_empty_set_says_it_holds():
    assert fails_for(sp.EmptySet) == "holds for every p ∈ [0, 1)"
    assert fails_for(sp.Interval.Ropen(0, sp.Rational(1, 5))) == "fails for p ∈ [0, 1/5)"
    sources = [(ROOT / "clhf_exact" / "claims" / name).read_text() for name in ("proposition_3.py", "proposition_4.py")]
    assert not any("fails for p ∈ {format_set" in source for source in sources)


def test_the_design_notes_state_the_float_sums_python_gives():
    text = (ROOT / "docs" / "design.md").read_text()
    match = re.search(
        r"thirty steps of cost 0\.2 and twenty of −0\.3 sum to ([0-9.e-]+) > 0 \(the 0\.2 first; "
        r"([0-9.e-]+) with the\s+−0\.3\s+first\)",
        text,
    )
    assert match, "the tie-rule sentence of docs/design.md"
    forward, backward = 0.0, 0.0
    for cost in [0.2] * 30 + [-0.3] * 20:
        forward += cost
    for cost in [-0.3] * 20 + [0.2] * 30:
        backward += cost
    assert f"{forward:.3g}" == match.group(1) and f"{backward:.3g}" == match.group(2)
    assert "4.4e-15" not in text


def test_proposition_4_legend_entries_are_all_distinct(tmp_path, monkeypatch):
    captured = {}

    def keep(figure, path, options=None):
        legend = figure.legends[0]
        captured["entries"] = [
            (
                text.get_text(),
                handle.get_color() if hasattr(handle, "get_color") else None,
                handle.get_linestyle(),
                handle.get_alpha(),
            )
            for text, handle in zip(legend.get_texts(), legend.legend_handles)
        ]
        return save_figure(figure, path, options)

    monkeypatch.setattr(proposition_4, "save_figure", keep)
    proposition_4.plot_proposition_4(tmp_path / "p4.png", p_values=(Fraction(3, 10),), points=5)
    entries = captured["entries"]
    labels = [entry[0] for entry in entries]
    symbols = [entry[1:] for entry in entries]
    assert len(set(labels)) == len(labels)
    lines = [symbol for symbol in symbols if symbol[0] is not None]
    assert len(set(map(str, lines))) == len(lines), entries  # no two lines drawn alike (P_c1 and v_c1 were)


def test_svg_text_is_kept_as_text(tmp_path):
    with figure_style():
        figure, axis = pyplot().subplots()
        axis.plot([0, 1], [0, 1], label="violation probability")
        axis.set_xlabel("searchable label")
        path = save_figure(figure, tmp_path / "f.png", FigureOptions(format="svg"))
    root = ElementTree.parse(path).getroot()
    texts = " ".join("".join(node.itertext()) for node in root.iter("{http://www.w3.org/2000/svg}text"))
    assert "searchable label" in texts


def test_f1_is_a_dash_when_there_are_no_positives_like_recall():
    import math

    from clhf_exact.experiments.plan import SUMMARY_METRICS, ExperimentPlan, summary_markdown

    plan = ExperimentPlan.quick(variants=("binding",), methods=("ccpg-pc",), steps=(100,))
    row = {
        "variant": "binding",
        "method": "ccpg-pc",
        "steps": 100,
        "trajectories": 10,
        "seeds": 2,
        "compliant": 2,
        "optimised_compliant": 2,
        "optimum": 1.0,
        "unconstrained_optimum": 1.0,
        **{f"{m}_{s}": 0.5 for m in SUMMARY_METRICS for s in ("mean", "se")},
    }
    row.update(exact_f1_mean=1.0, exact_f1_se=0.0, exact_recall_mean=math.nan, exact_recall_se=math.nan)
    line = next(line for line in summary_markdown([row], plan).splitlines() if line.startswith("| CCPG w/ PC"))
    cells = [cell.strip() for cell in line.strip("|").split("|")]
    assert cells[8:10] == ["—", "—"]  # F1 exact, recall exact: no positives, nothing to recover
    assert cells[10] == "0.5 ± 0.5"  # the held-out F1, which has positives, is shown
