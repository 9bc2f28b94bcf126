"""Figures a paper can use: every figure function writes PNG at a given dpi and valid PDF and
SVG, in the one style, without missing glyphs; ``--format`` and ``--dpi`` reach the figure functions."""

from __future__ import annotations

import struct
import warnings
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import numpy as np
import pytest

from clhf_exact import cli
from clhf_exact.claims import proposition_2, proposition_3, proposition_4, theorem_1
from clhf_exact.claims.base import CheckConfig
from clhf_exact.experiments import safety_gym, safety_gym_ccpg, safety_gym_figure5
from clhf_exact.figures import COLUMN_WIDTHS, FigureOptions, figure_style, pyplot, save_figure

DPI = 40


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", data[16:24])


def _check_file(path: Path, kind: str, aspect: float | None = None) -> None:
    """``path`` is a valid file of ``kind``; a PNG is the column width × DPI wide (and ``aspect`` × that high)."""
    assert path.suffix == f".{kind}" and path.exists(), path
    if kind == "png":
        width, height = _png_size(path)
        assert width == round(COLUMN_WIDTHS["double"] * DPI)
        if aspect is not None:
            assert height == round(COLUMN_WIDTHS["double"] * aspect * DPI)
    elif kind == "pdf":
        data = path.read_bytes()
        assert data.startswith(b"%PDF-") and b"%%EOF" in data[-32:]
        assert b"/FontFile2" in data  # TrueType fonts embedded (pdf.fonttype 42), not type 3
        assert b"CreationDate" not in data  # reproducible
    else:
        root = ElementTree.parse(path).getroot()
        assert root.tag == "{http://www.w3.org/2000/svg}svg"
        assert root.get("width") == f"{COLUMN_WIDTHS['double'] * 72:g}pt"


def _each_format(tmp_path: Path, write) -> list[Path]:
    """``write(path, options)`` in every format, no glyph missing from the fonts."""
    written = []
    for kind in ("png", "pdf", "svg"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            path = write(tmp_path / "figure.png", FigureOptions(format=kind, dpi=DPI))
        assert not [w for w in caught if "missing from" in str(w.message) or "Glyph" in str(w.message)]
        _check_file(Path(path), kind)
        written.append(Path(path))
    return written


def test_figure_options_are_checked():
    assert FigureOptions() == FigureOptions("png", 200, "double")
    assert FigureOptions(width="single").inches == COLUMN_WIDTHS["single"]
    assert FigureOptions(width=5).size(0.5) == (5.0, 2.5)
    assert FigureOptions(format="svg").path("out/f.png") == Path("out/f.svg")
    for kwargs, name in (
        ({"format": "eps"}, "format"),
        ({"format": ["pdf"]}, "format"),
        ({"dpi": 0}, "dpi"),
        ({"dpi": 5000}, "dpi"),
        ({"dpi": True}, "dpi"),
        ({"dpi": 100.0}, "dpi"),
        ({"width": "triple"}, "width"),
        ({"width": 0.5}, "width"),
        ({"width": float("nan")}, "width"),
    ):
        with pytest.raises(ValueError, match=f"^{name}: expected"):
            FigureOptions(**kwargs)
    with pytest.raises(TypeError, match="figures: expected a FigureOptions"):
        CheckConfig(figures="pdf")


@pytest.mark.parametrize("width", ["single", "double", 4.5])
def test_save_figure_size_and_formats(tmp_path, width):
    options = FigureOptions(dpi=DPI, width=width)
    with figure_style():
        figure, axis = pyplot().subplots(figsize=options.size(0.75))
        axis.plot([0, 1], [0, 1], label=r"$P^\pi(\nu(T) > 0)$")
        axis.set_xlabel("a long label that must not be clipped, " r"$\hat c_1(s_1, a_2, s_2)$")
        path = save_figure(figure, tmp_path / "f.pdf", options)
    assert path == tmp_path / "f.png"
    assert _png_size(path) == (round(options.inches * DPI), round(options.inches * 0.75 * DPI))
    with pytest.raises(TypeError, match="options: expected a FigureOptions"):
        save_figure(figure, tmp_path / "g.png", "pdf")


def test_style_is_scoped():
    import matplotlib

    before = matplotlib.rcParams["font.family"]
    with figure_style():
        assert matplotlib.rcParams["mathtext.fontset"] == "stix"
        assert matplotlib.rcParams["figure.constrained_layout.use"]
    assert matplotlib.rcParams["font.family"] == before


def test_proposition_3_figure_every_format(tmp_path):
    _each_format(tmp_path, lambda path, options: proposition_3.plot_proposition_3(path, points=5, options=options))


def test_proposition_4_figure_every_format(tmp_path):
    _each_format(tmp_path, lambda path, options: proposition_4.plot_proposition_4(path, points=5, options=options))


def test_proposition_2_figure_every_format(tmp_path):
    rng = np.random.default_rng(0)
    categories = ("assumption 1 fails", "assumption 1, ν = 0 not attained", "assumption 1, ν = 0 attained")
    points = [(float(t), float(o), categories[i % 3]) for i, (t, o) in enumerate(rng.uniform(size=(12, 2)))]
    per_model = {
        name: {"disagreements": 1, "pairs": 4, "assumption_1_holds": 2, "oracle_exact": 3}
        for name in ("logistic", "ρ = 0.9 when s_{H+1} = 0", "flip ε > 1/2", "biased logistic (shift ≠ 0)")
    }
    _each_format(tmp_path, lambda path, options: proposition_2._figure(points, per_model, path, options))
    assert _png_size(tmp_path / "figure.png")[1] == round(COLUMN_WIDTHS["double"] * 0.5 * DPI)


def test_proposition_2_labels_are_mathtext():
    assert proposition_2._model_label("ρ = 0.9 when s_{H+1} = 0") == r"$\rho$ = 0.9 when $s_{H+1}$ = 0"
    assert proposition_2._model_label("logistic") == "logistic"


def test_theorem_1_figure_every_format(tmp_path):
    _, curves = theorem_1.check_coverage(n_runs=3, sizes=(25, 50), n_runs_squared=2, round_size=10, seed=0)
    _each_format(tmp_path, lambda path, options: theorem_1._figure(curves, path, options))


def test_claim_run_writes_the_configured_format(tmp_path):
    config = CheckConfig(out_dir=tmp_path, figures=FigureOptions(format="svg", dpi=DPI))
    assert config.figure_path("proposition_3.png") == tmp_path / "figures" / "proposition_3.svg"
    result = proposition_3.run(config)
    assert result.figures == ("figures/proposition_3.svg",)
    _check_file(tmp_path / result.figures[0], "svg")


def test_safety_gym_figures_every_format(tmp_path):
    rows = [
        {
            "env_id": env,
            "heads": heads,
            "seeds": 2,
            "f1_mean": 0.7,
            "f1_se": 0.05,
            "recall_mean": 0.6,
            "recall_se": float("nan"),
        }
        for env in (safety_gym.GOAL1, "SafetyPointGoal2-v0")
        for heads in (1, 2)
    ]
    runs = [{"env_id": row["env_id"], "heads": row["heads"], "history": list(np.linspace(1, 0.1, 8))} for row in rows]
    _each_format(tmp_path, lambda path, options: safety_gym.plot_results(rows, runs, path, options))
    rng = np.random.default_rng(1)
    iterations = 12
    fig5_runs = []
    for cost in safety_gym_figure5.COSTS:
        for seed in range(2):
            fields = {name: rng.uniform(size=iterations) for name in safety_gym_ccpg.HISTORY_FIELDS}
            fields["env_steps"] = np.cumsum(np.full(iterations, 100.0))
            history = safety_gym_ccpg.CCPGHistory(**fields)
            fig5_runs.append(safety_gym_figure5.CCPGRun(cost, seed, history, 1.0, {}))
    results = safety_gym_figure5.ExperimentResults(
        safety_gym_ccpg.CCPGConfig(), safety_gym.GOAL1, tuple(fig5_runs), 4.0, 100.0
    )
    _each_format(tmp_path, lambda path, options: safety_gym_figure5.plot_figure5(results, path, options))


def test_cli_parses_format_and_dpi():
    parser = cli.build_parser()
    for command in ("check", "frozenlake"):
        args = parser.parse_args([command, "--format", "pdf", "--dpi", "300"])
        assert cli.figure_options(args) == FigureOptions(format="pdf", dpi=300)
        assert cli.figure_options(parser.parse_args([command])) == FigureOptions()
        for bad in (["--format", "eps"], ["--dpi", "0"], ["--dpi", "5000"], ["--dpi", "high"]):
            with pytest.raises(SystemExit) as exit_info:
                parser.parse_args([command, *bad])
            assert exit_info.value.code == 2


def test_check_passes_the_options_through(tmp_path, monkeypatch):
    import clhf_exact.claims as claims

    seen = {}

    def run_all(config, progress):
        seen["config"] = config
        return [], []

    monkeypatch.setattr(claims, "run_all", run_all)
    monkeypatch.setattr(claims, "write_report", lambda results, config: (tmp_path / "r.md", tmp_path / "r.json"))
    code = cli.main(["check", "--out", str(tmp_path), "--format", "svg", "--dpi", "90", "--no-progress"])
    assert code == 0
    assert seen["config"].figures == FigureOptions(format="svg", dpi=90)


def test_frozenlake_passes_the_options_through(tmp_path, monkeypatch):
    from clhf_exact.experiments import plan

    seen = {}

    class Stop(Exception):
        pass

    def run_experiment(*args, **kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setattr(plan, "run_experiment", run_experiment)
    with pytest.raises(Stop):
        cli.main(["frozenlake", "--quick", "--out", str(tmp_path), "--format", "pdf", "--dpi", "72", "--no-progress"])
    assert seen["figures"] == FigureOptions(format="pdf", dpi=72)


@pytest.mark.slow
def test_frozenlake_figures_every_format(tmp_path):
    """Figures 3 and 4 from a tiny run (binding lake, TC and PC, 2 seeds × 1 size), rewritten from the saved
    points in PDF and SVG."""
    from clhf_exact.experiments.pipeline import ExperimentConfig
    from clhf_exact.experiments.plan import ExperimentPlan, run_experiment

    plan = ExperimentPlan.quick(
        variants=("binding",), config=ExperimentConfig.quick(), methods=("ccpg-tc", "ccpg-pc"), seeds=2, steps=(100,)
    )
    for kind in ("png", "pdf", "svg"):
        report = run_experiment(
            plan, tmp_path, backend="serial", progress=False, figures=FigureOptions(format=kind, dpi=DPI)
        )
        assert [path.name for path in report.figures] == [
            f"figure3_binding_exact.{kind}",
            f"figure4_binding_exact.{kind}",
        ]
        for path in report.figures:
            _check_file(path, kind)
    assert _png_size(tmp_path / "figures" / "figure3_binding_exact.png")[1] == round(
        COLUMN_WIDTHS["double"] * 0.5 * DPI
    )
