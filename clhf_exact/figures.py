"""Figures, one way for the whole package (every figure function of the claims and the experiments uses it).

- :class:`FigureOptions`: the file format (PNG for reports, PDF or SVG for papers), the resolution and the width
  (one column of a two-column paper, :data:`COLUMN_WIDTHS`, or the full text width, the default);
- :func:`figure_style`: the one matplotlib style (:data:`FIGURE_STYLE`: STIX serif text and STIX mathtext, so that
  ``$P^\\pi(\\nu(T) > 0)$`` and the words around it share one typeface; sizes for print at column width; constrained
  layout, so that labels and legends placed outside the axes are never clipped);
- :func:`legend_below` and :func:`figure_legend`: legends outside the axes, so that they never cover data;
- :func:`pyplot`: matplotlib's pyplot on the Agg backend; :func:`save_figure`: write and close a figure.

It sits below the claims, the experiments and the CLI's argument types, which all read it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

from clhf_exact._validation import check_choice, check_number, check_positive_int

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn, not with the package
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.legend import Legend
    from matplotlib.typing import RcKeyType

#: The file formats a figure can be written in: a raster image that reports embed, and two vector formats.
FIGURE_FORMATS = ("png", "pdf", "svg")
#: Figure widths in inches: one column and the full text width of a two-column paper (ICML, AAAI, IEEE: 3.25–3.5
#: and 6.75–7.0).
COLUMN_WIDTHS = {"single": 3.4, "double": 7.0}
#: Dots per inch of a PNG (a 7 in figure is then 1400 pixels wide); in PDF and SVG only rasterised parts use it.
DEFAULT_DPI = 200
#: The accepted range of ``dpi``: past 1200 a double-column PNG is beyond 8400 × 5000 pixels for no visible gain.
DPI_RANGE = (10, 1200)

#: The one matplotlib style of every figure (applied by :func:`figure_style`). Sizes are for print at
#: :data:`COLUMN_WIDTHS`: 8 pt text, 7 pt ticks and legends. STIX for text and mathtext alike (both ship with
#: matplotlib, with every Greek letter and relation the labels use). TrueType fonts in PDF (type 42: the fonts
#: publishers ask for, not type 3), text as text in SVG (``<text>`` elements: searchable, selectable and editable;
#: a viewer without STIX falls back to another serif font).
FIGURE_STYLE: dict[RcKeyType, Any] = {
    "font.family": "serif",
    "font.serif": ["STIXGeneral", "DejaVu Serif"],
    "mathtext.fontset": "stix",
    "font.size": 8,
    "axes.titlesize": 8,
    "axes.labelsize": 8,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "legend.fontsize": 7,
    "legend.title_fontsize": 7,
    "figure.titlesize": 9,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "lines.linewidth": 1.2,
    "lines.markersize": 4,
    "legend.framealpha": 0.9,
    "legend.handlelength": 1.8,
    "figure.constrained_layout.use": True,
    "savefig.bbox": None,
    "pdf.fonttype": 42,
    "ps.fonttype": 42,
    "svg.fonttype": "none",
    "svg.hashsalt": "clhf_exact",
}


@dataclasses.dataclass(frozen=True)
class FigureOptions:
    """How a figure is written.

    Attributes:
        format: one of :data:`FIGURE_FORMATS`; the file gets this suffix whatever the name asked for.
        dpi: dots per inch (PNG pixels = inches × dpi), in :data:`DPI_RANGE`.
        width: ``"single"`` or ``"double"`` (:data:`COLUMN_WIDTHS`), or a width in inches in (1, 20]; each figure
            keeps its own aspect ratio, so the height follows.
    """

    format: str = "png"
    dpi: int = DEFAULT_DPI
    width: str | float = "double"

    def __post_init__(self) -> None:
        check_choice("format", self.format, FIGURE_FORMATS)
        object.__setattr__(self, "dpi", check_positive_int("dpi", self.dpi, *DPI_RANGE))
        if isinstance(self.width, str):
            check_choice("width", self.width, tuple(COLUMN_WIDTHS))
        else:
            object.__setattr__(self, "width", check_number("width", self.width, 1, 20, low_open=True))

    @property
    def inches(self) -> float:
        """The figure's width in inches."""
        return COLUMN_WIDTHS[self.width] if isinstance(self.width, str) else self.width

    def size(self, aspect: float) -> tuple[float, float]:
        """``(width, height)`` in inches for a figure whose height is ``aspect`` × its width."""
        return self.inches, self.inches * check_number("aspect", aspect, 0, 10, low_open=True)

    def path(self, path: str | os.PathLike[str]) -> Path:
        """``path`` with this format's suffix."""
        return Path(path).with_suffix(f".{self.format}")


def check_figure_options(options: FigureOptions | None, name: str = "figures") -> FigureOptions:
    """``options`` if it is a :class:`FigureOptions`, the defaults for ``None``."""
    if options is None:
        return FigureOptions()
    if not isinstance(options, FigureOptions):
        raise TypeError(f"{name}: expected a FigureOptions or None, got {type(options).__name__}")
    return options


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (figures are only written to files)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """Inside: matplotlib with :data:`FIGURE_STYLE` (and the Agg backend); the caller's rcParams are restored after.

    A figure takes its fonts, sizes and layout engine when it is created and its mathtext fonts when it is drawn,
    so a figure function builds and saves its figure inside one ``with figure_style():``."""
    import matplotlib

    pyplot()
    with matplotlib.rc_context(FIGURE_STYLE):
        yield


def legend_below(axis: Axes, handles: Sequence[Artist] | None = None, ncols: int = 1, gap: float = 4.0) -> Legend:
    """A legend of ``axis`` under it, below its tick labels and x label (so over no data); constrained layout
    (:data:`FIGURE_STYLE`) makes room for it. ``handles``: explicit handles, else the axis' labelled artists.

    The offset is in points from :data:`FIGURE_STYLE`'s sizes: ticks, tick labels, label pad and one line of label."""
    import matplotlib
    import matplotlib.transforms

    rc = matplotlib.rcParams
    below = (
        max(rc["xtick.major.size"], 0)
        + rc["xtick.major.pad"]
        + _points(rc["xtick.labelsize"])
        + (rc["axes.labelpad"] + 1.25 * _points(rc["axes.labelsize"]) if axis.get_xlabel() else 0)
        + gap
    )
    # offset_copy reads only fig.dpi_scale_trans, which the SubFigure an axis may sit on has too; the stubs take Figure.
    anchor = matplotlib.transforms.offset_copy(
        axis.transAxes,
        fig=axis.figure,  # type: ignore[arg-type]
        y=-below,
        units="points",
    )
    kwargs = {} if handles is None else {"handles": handles}
    return axis.legend(
        **kwargs, loc="upper center", bbox_to_anchor=(0.5, 0), bbox_transform=anchor, ncols=ncols, frameon=False
    )


def figure_legend(
    figure: Figure, axes: Iterable[Axes] | None = None, handles: Sequence[Artist] | None = None, ncols: int = 3
) -> Legend:
    """One legend for the whole figure, under the axes (constrained layout's ``"outside lower center"``): the
    labelled artists of ``axes`` (each label once, in order of appearance) or ``handles``."""
    if handles is None:
        seen: dict = {}
        for axis in axes if axes is not None else figure.axes:
            for handle, label in zip(*axis.get_legend_handles_labels()):
                seen.setdefault(label, handle)
        handles = [handle for handle in seen.values()]
        labels = list(seen)
    else:
        labels = [handle.get_label() for handle in handles]
    return figure.legend(
        handles, labels, loc="outside lower center", ncols=min(ncols, max(len(labels), 1)), frameon=False
    )


def _points(size) -> float:
    """A font size from rcParams (a number or a name such as ``"small"``) in points."""
    from matplotlib.font_manager import FontProperties

    return FontProperties(size=size).get_size_in_points()


def save_figure(figure: Figure, path: str | os.PathLike[str], options: FigureOptions | None = None) -> Path:
    """Write ``figure`` to ``path`` in ``options``' format (the suffix replaced by it) at its dpi, then close it.

    The file is reproducible: PDF and SVG carry no creation date. Returns the path written."""
    options = check_figure_options(options, "options")
    path = options.path(path)
    metadata = {"png": None, "pdf": {"CreationDate": None, "ModDate": None}, "svg": {"Date": None}}[options.format]
    with figure_style():
        figure.savefig(path, format=options.format, dpi=options.dpi, metadata=metadata)
    pyplot().close(figure)
    return path


__all__ = [
    "COLUMN_WIDTHS",
    "DEFAULT_DPI",
    "DPI_RANGE",
    "FIGURE_FORMATS",
    "FIGURE_STYLE",
    "FigureOptions",
    "check_figure_options",
    "figure_legend",
    "figure_style",
    "legend_below",
    "pyplot",
    "save_figure",
]
