"""The build's progress display: a rich live table on a terminal, plain log lines elsewhere.

One line per stage (hazard ... publish) with its state (waiting, running, cached, done,
failed), its elapsed wall time in seconds and its figures; a bar for the traffic
simulation (fed by ``stage_traffic(..., progress=callback)``) and a pulsing bar while the
planner's solver runs (the solver reports no fraction).

:class:`PlainDisplay` does nothing beyond a log line per stage (the build itself logs the
figures): it is what CI, ``--quiet`` and deployment runs get.  :func:`make_display`
chooses: live only when asked for and stderr is a terminal.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from flows.registry import STAGE_NAMES

log = logging.getLogger("uavcover")

#: the stages shown, in build order (the registry's)
DEFAULT_STAGES = STAGE_NAMES

#: stages whose bar is a fraction (traffic) or a pulse (the solver)
FRACTION_STAGES = ("traffic",)
PULSE_STAGES = ("plan",)


def figures_text(figures: Mapping[str, Any], max_items: int = 4) -> str:
    """The first ``max_items`` scalar figures as ``k=v`` (floats to 4 significant digits)."""
    parts = []
    for k, v in figures.items():
        if isinstance(v, bool):
            parts.append(f"{k}={v}")
        elif isinstance(v, float):
            parts.append(f"{k}={v:.4g}")
        elif isinstance(v, int | str):
            parts.append(f"{k}={v}")
        elif isinstance(v, Mapping):  # planning figures: one dict per strategy
            obj = v.get("objective_mbps")
            if isinstance(obj, int | float):
                parts.append(f"{k}.objective_mbps={obj:.4g}")
        if len(parts) >= max_items:
            break
    return ", ".join(parts)


class PlainDisplay:
    """No live output: the build's own log lines carry the figures; cached stages are logged."""

    live = False

    def __init__(self, stages: Sequence[str] = DEFAULT_STAGES) -> None:
        self.stages = tuple(stages)
        self.state: dict[str, str] = {s: "waiting" for s in self.stages}
        self.seconds: dict[str, float] = {}
        self.figures: dict[str, Mapping[str, Any]] = {}
        self.fraction: dict[str, float] = {}
        self._t0: dict[str, float] = {}

    def __enter__(self) -> PlainDisplay:
        return self

    def __exit__(self, *exc: object) -> None:
        for s, st in self.state.items():
            if st == "running" and exc and exc[0] is not None:
                self.state[s] = "failed"

    def note(self, text: str) -> None:
        """A message before the stages start (e.g. 'starting Prefect')."""
        log.info("%s", text)

    def start(self, stage: str) -> None:
        self.state[stage] = "running"
        self._t0[stage] = time.perf_counter()

    def progress(self, stage: str, fraction: float) -> None:
        self.fraction[stage] = float(min(max(fraction, 0.0), 1.0))

    def done(self, stage: str, seconds: float, figures: Mapping[str, Any], *, cached: bool = False) -> None:
        self.state[stage] = "cached" if cached else "done"
        self.seconds[stage] = float(seconds)
        self.figures[stage] = dict(figures)
        self.fraction[stage] = 1.0
        if cached:
            log.info("stage %-8s cached (inputs, settings and code unchanged)", stage)


class LiveDisplay(PlainDisplay):
    """A rich ``Live`` table on stderr, refreshed 4 times a second."""

    live = True
    _ICON = {"waiting": "[dim]·[/]", "running": "[yellow]▶[/]", "done": "[green]✓[/]",
             "cached": "[cyan]↺[/]", "failed": "[red]✗[/]"}

    def __init__(self, stages: Sequence[str] = DEFAULT_STAGES, console: Any = None) -> None:
        super().__init__(stages)
        from rich.console import Console

        self.console = console or Console(stderr=True)
        self._note = ""
        self._live = None
        self._started = time.perf_counter()

    def __enter__(self) -> LiveDisplay:
        from rich.live import Live

        self._live = Live(self, console=self.console, refresh_per_second=4, transient=False,
                          redirect_stdout=True, redirect_stderr=True)
        self._live.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        super().__exit__(*exc)
        if self._live is not None:
            self._live.refresh()
            self._live.__exit__(*exc)
            self._live = None

    def note(self, text: str) -> None:
        self._note = text

    def done(self, stage: str, seconds: float, figures: Mapping[str, Any], *, cached: bool = False) -> None:
        super().done(stage, seconds, figures, cached=False)
        self.state[stage] = "cached" if cached else "done"

    def _bar(self, stage: str, width: int = 20) -> str:
        st = self.state[stage]
        if st != "running":
            return ""
        if stage in FRACTION_STAGES:
            f = self.fraction.get(stage, 0.0)
            n = int(round(f * width))
            return f"[magenta]{'━' * n}[/][dim]{'━' * (width - n)}[/] {100 * f:5.1f}%"
        if stage in PULSE_STAGES:
            pos = int((time.perf_counter() * 8) % width)
            return "[dim]" + "━" * pos + "[/][magenta]━━━[/][dim]" + "━" * max(width - pos - 3, 0) + "[/] solving"
        return ""

    def __rich__(self) -> Any:
        from rich.table import Table

        t = Table(box=None, show_header=False, pad_edge=False, expand=False)
        t.add_column(width=1)
        t.add_column(style="bold", min_width=8)
        t.add_column(justify="right", min_width=8)
        t.add_column(overflow="ellipsis", no_wrap=True, max_width=110)
        now = time.perf_counter()
        for s in self.stages:
            st = self.state[s]
            if st == "running":
                secs = f"{now - self._t0[s]:.1f} s"
                text = self._bar(s)
            elif st in ("done", "cached"):
                secs = f"{self.seconds[s]:.1f} s"
                text = ("[cyan]cached[/] " if st == "cached" else "") + figures_text(self.figures.get(s, {}))
            else:
                secs, text = "", ""
            t.add_row(self._ICON[st], s, secs, text)
        if self._note and all(v == "waiting" for v in self.state.values()):
            t.add_row("", "", "", f"[dim]{self._note} ({now - self._started:.0f} s)[/]")
        return t


def make_display(*, live: bool, stages: Sequence[str] = DEFAULT_STAGES) -> PlainDisplay:
    """A :class:`LiveDisplay` when ``live`` and stderr is a terminal, else a :class:`PlainDisplay`."""
    if live and sys.stderr.isatty():
        return LiveDisplay(stages)
    return PlainDisplay(stages)
