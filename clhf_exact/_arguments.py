"""Argument types and shared options of the `clhf-exact` commands (argparse), below every command in the layers.

The command line (:mod:`clhf_exact.cli`) and the experiment commands built in their own modules
(:mod:`clhf_exact.experiments.safety_gym`, :mod:`clhf_exact.experiments.safety_gym_figure5`) take their argument types
and the figure options ``--format``/``--dpi`` from here, so no experiment module imports the command line above it.
Every type raises :class:`argparse.ArgumentTypeError`, which argparse turns into its usage message and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from clhf_exact._validation import MAX_STEPS

#: Seeds are below this: ``torch.Generator.manual_seed`` overflows at 2**64 and the checks derive seeds from the
#: given one, so a seed is bounded where numpy and torch both take it and what is derived from it (checked at parse
#: time, not after minutes of work).
SEED_LIMIT = 2**32


def non_negative_int(text: str) -> int:
    """An argparse type: a seed, an integer in [0, :data:`SEED_LIMIT`)."""
    value = _integer(text, 0)
    if value >= SEED_LIMIT:
        raise argparse.ArgumentTypeError(
            f"expected a seed below 2**32 = {SEED_LIMIT} (what numpy and torch accept), got {value}"
        )
    return value


def positive_int(text: str) -> int:
    """An argparse type: an integer >= 1 (a count)."""
    return _integer(text, 1)


def nonzero_int(text: str) -> int:
    """An argparse type for ``--n-jobs``: a non-zero integer (joblib's -1 = all cores, -2 = all but one, ...)."""
    value = _integer(text, None)
    if value == 0:
        raise argparse.ArgumentTypeError("expected a non-zero integer (-1 = all cores), got 0")
    return value


def _integer(text: str, minimum: int | None) -> int:
    expected = "an integer" if minimum is None else f"an integer >= {minimum}"
    try:
        value = int(text.strip(), 10)
    except (AttributeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if minimum is not None and value < minimum:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
    return value


def existing_folder(text: str) -> str:
    """An argparse type: an existing, readable directory (``--results DIR``)."""
    if not text or not text.strip():
        raise argparse.ArgumentTypeError(f"expected a folder path, got {text!r}")
    folder = Path(text)
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(
            f"expected an existing folder, got {text!r}, which "
            + ("is a file" if folder.exists() else "does not exist")
        )
    if not os.access(folder, os.R_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"expected a readable folder, got {text!r}")
    return text


def output_folder(text: str) -> str:
    """An argparse type: a folder that is, or can be created as, a writable directory.

    Proven rather than guessed (permission bits say nothing for root or on a read-only filesystem): the missing
    part of the path is created, a temporary file written into it and deleted, and the folders this created are
    removed again. The command creates the folder for real when it writes its results.
    """
    if not text or not text.strip():
        raise argparse.ArgumentTypeError(f"expected a folder path, got {text!r}")
    folder = Path(text)
    if folder.exists() and not folder.is_dir():
        raise argparse.ArgumentTypeError(f"expected a folder, got {text!r}, which is an existing file")
    created = [parent for parent in (folder, *folder.parents) if not parent.exists()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder, prefix=".clhf-exact-write-probe.") as probe:
            probe.write(b"probe")
            probe.flush()
    except OSError as error:
        raise argparse.ArgumentTypeError(
            f"expected a folder that can be created and written, got {text!r}: {error.strerror or error}"
        ) from None
    finally:
        for parent in created:  # deepest first
            try:
                parent.rmdir()
            except OSError:
                break
    return text


def comma_names(text: str) -> tuple[str, ...]:
    """An argparse type: a comma-separated list of names (the command checks them against its choices)."""
    items = tuple(item.strip() for item in text.split(","))
    if not text.strip() or any(not item for item in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return items


def comma_positive_ints(text: str) -> tuple[int, ...]:
    """An argparse type: a comma-separated list of integers >= 1, e.g. ``500,1000``."""
    items = tuple(item.strip() for item in text.split(","))
    try:
        values = tuple(int(item, 10) for item in items)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if any(value < 1 for value in values):
        raise argparse.ArgumentTypeError(f"expected comma-separated integers >= 1, got {text!r}")
    if any(value > MAX_STEPS for value in values):
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers <= {MAX_STEPS} (10**9 steps, the "
            f"largest demonstration size), got {text!r:.100}"
        )
    return values


def add_figure_options(parser: argparse.ArgumentParser) -> None:
    """``--format`` and ``--dpi`` of a command that writes figures (read back by :func:`figure_options`)."""
    from clhf_exact.figures import DEFAULT_DPI, DPI_RANGE, FIGURE_FORMATS

    parser.add_argument(
        "--format",
        dest="figure_format",
        default="png",
        choices=FIGURE_FORMATS,
        help="figure file format: png (default, embedded in the Markdown reports), or the vector "
        "formats pdf and svg for a paper",
    )
    parser.add_argument(
        "--dpi",
        dest="figure_dpi",
        type=_dpi,
        default=DEFAULT_DPI,
        help=f"figure resolution in dots per inch, {DPI_RANGE[0]}..{DPI_RANGE[1]} (default "
        f"{DEFAULT_DPI}; a PNG is 7 in wide, so 1400 pixels at 200)",
    )


def _dpi(text: str) -> int:
    from clhf_exact.figures import DPI_RANGE

    value = _integer(text, DPI_RANGE[0])
    if value > DPI_RANGE[1]:
        raise argparse.ArgumentTypeError(f"expected an integer between {DPI_RANGE[0]} and {DPI_RANGE[1]}, got {value}")
    return value


def figure_options(args: argparse.Namespace):
    """The :class:`~clhf_exact.figures.FigureOptions` of ``--format`` and ``--dpi``."""
    from clhf_exact.figures import FigureOptions

    return FigureOptions(format=args.figure_format, dpi=args.figure_dpi)
