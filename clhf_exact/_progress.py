"""Progress bars for the exact calls that take seconds: solver stages as steps of one bar (tqdm)."""

from __future__ import annotations

from collections.abc import Sequence

from clhf_exact._validation import check_bool


class Stages:
    """A bar of named stages (``with Stages(["layered MDP", "LP (HIGHS)", "re-evaluation"], True, "C-CMDP")``).

    A solver call is one blocking step, so the bar shows which stage runs and how long the finished ones took, not a
    fraction of the solver's work. ``enabled=False`` draws nothing (the default of every ``progress=``).
    """

    def __init__(self, names: Sequence[str], enabled: bool, description: str):
        self._names = list(names)
        self._bar = None
        if check_bool("progress", enabled):
            from tqdm.auto import tqdm  # noqa: PLC0415 (only when a bar is asked for)

            self._bar = tqdm(total=len(self._names), desc=description, unit="stage")
            self._bar.set_postfix_str(self._names[0])
        self._done = 0

    def next(self) -> None:
        """The current stage is finished; the bar names the next one."""
        self._done += 1
        if self._bar is not None:
            self._bar.update(1)
            if self._done < len(self._names):
                self._bar.set_postfix_str(self._names[self._done])

    def __enter__(self) -> Stages:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *exc: object) -> None:
        if self._bar is not None:
            if exc_type is None:  # the last stage ends with the call
                self._bar.update(len(self._names) - self._done)
            self._bar.close()
