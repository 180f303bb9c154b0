"""The build's progress display and its logging: one line per stage, warnings through the display.

A rich live table on a terminal, plain log lines elsewhere.  One line per stage (hazard
... publish) with its state (waiting, running, cached, done, failed), its elapsed wall
time in seconds and a few rounded figures (:func:`flows.stages.summary_line`, the one
place that chooses them); a bar for the traffic simulation (fed by
``stage_traffic(..., progress=callback)``) and a pulsing bar while the planner's solver
runs (the solver reports no fraction).

:class:`PlainDisplay` logs that one line per stage on the ``uavcover.progress`` logger:
it is what CI, pipes and deployment runs get.  :func:`make_display` chooses: live only
when asked for and stderr is a terminal.

:class:`BuildLogging` is the logging of one ``uavcover build`` (what the CLI shows):

* default: the stage lines and every warning, one line each (``HH:MM:SS message``);
* ``quiet``: warnings and errors only;
* ``verbose``: everything, at DEBUG (every figure of every stage, the planner's
  details, Prefect's own run logs).

Warnings (``warnings.warn`` and WARNING records) are written to ``sys.stderr`` as it is
when they happen, so under the live display they print above the table, not into it.
Off ``verbose``, Prefect's console output (flow-run chatter, failure tracebacks around a
user error that the CLI reports in one line anyway) and ``distributed``'s INFO lines are
not shown; Prefect's API still records every run log.
"""

from __future__ import annotations

import logging
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from flows.registry import STAGE_NAMES
from flows.stages import summary_line

log = logging.getLogger("uavcover")
#: the logger of the lines every build shows (stage lines, notes)
progress_log = logging.getLogger("uavcover.progress")

#: the stages shown, in build order (the registry's)
DEFAULT_STAGES = STAGE_NAMES

#: stages whose bar is a fraction (traffic) or a pulse (the solver)
FRACTION_STAGES = ("traffic",)
PULSE_STAGES = ("plan",)


class PlainDisplay:
    """No live output: one ``uavcover.progress`` log line per stage (cached or not) and per note."""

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
        progress_log.info("%s", text)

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
        if not self.live:
            progress_log.info("%-8s %6.1f s  %s%s", stage, seconds, "cached  " if cached else "",
                              summary_line(stage, figures))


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
        self._live: Any = None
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
                text = ("[cyan]cached[/] " if st == "cached" else "") + summary_line(s, self.figures.get(s, {}))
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


# --------------------------------------------------------------------------- logging
class _CurrentStderr(logging.Handler):
    """Writes each record to ``sys.stderr`` as it is at that moment (the live display's proxy when live)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            sys.stderr.write(self.format(record) + "\n")
            sys.stderr.flush()
        except Exception:  # noqa: BLE001 - logging must never fail a build
            self.handleError(record)


class _OneLineFormatter(logging.Formatter):
    """``HH:MM:SS message`` (``HH:MM:SS WARNING message`` above INFO), one line unless ``verbose``."""

    def __init__(self, verbose: bool) -> None:
        super().__init__(datefmt="%H:%M:%S")
        self.verbose = verbose

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        if self.verbose:
            if record.exc_info:
                msg += "\n" + self.formatException(record.exc_info)
        else:
            msg = " ".join(part.strip() for part in msg.splitlines() if part.strip()) if "\n" in msg else msg
        level = f"{record.levelname} " if record.levelno > logging.INFO or self.verbose else ""
        return f"{self.formatTime(record, self.datefmt)} {level}{msg}"


class _ShownRecords(logging.Filter):
    """What the build's log shows: WARNING and above; the progress lines unless quiet; all if verbose."""

    def __init__(self, *, verbose: bool, quiet: bool) -> None:
        super().__init__()
        self.verbose, self.quiet = verbose, quiet

    def filter(self, record: logging.LogRecord) -> bool:
        if self.verbose or record.levelno >= logging.WARNING:
            return True
        return not self.quiet and record.name == progress_log.name


class _DropAll(logging.Filter):
    """On Prefect's console handler off --verbose: the CLI's own lines say what happened."""

    def filter(self, record: logging.LogRecord) -> bool:
        return False


class BuildLogging:
    """The logging of one build, as a context manager (everything is restored on exit).

    Call :meth:`attach_prefect` once Prefect is imported (it configures its console
    handler at import).
    """

    def __init__(self, *, verbose: bool = False, quiet: bool = False) -> None:
        self.verbose, self.quiet = verbose, quiet
        self._handler = _CurrentStderr()
        self._handler.setFormatter(_OneLineFormatter(verbose))
        self._handler.addFilter(_ShownRecords(verbose=verbose, quiet=quiet))
        self._saved: dict[str, Any] = {}
        self._prefect_handlers: list[logging.Handler] = []
        self._drop = _DropAll()

    def __enter__(self) -> BuildLogging:
        self._saved = {"handlers": list(log.handlers), "level": log.level, "propagate": log.propagate,
                       "showwarning": warnings.showwarning,
                       "distributed": logging.getLogger("distributed").level}
        for h in list(log.handlers):
            log.removeHandler(h)
        log.addHandler(self._handler)
        log.setLevel(logging.DEBUG if self.verbose else logging.INFO)
        log.propagate = False
        warnings.showwarning = self._show_warning
        if not self.verbose:
            logging.getLogger("distributed").setLevel(logging.WARNING)
        if "prefect" in sys.modules:
            self.attach_prefect()
        return self

    def attach_prefect(self) -> None:
        """Off --verbose, silence Prefect's console handler(s) on the root logger."""
        if self.verbose:
            return
        from prefect.logging.handlers import PrefectConsoleHandler

        for h in logging.getLogger().handlers:
            if isinstance(h, PrefectConsoleHandler) and h not in self._prefect_handlers:
                h.addFilter(self._drop)
                self._prefect_handlers.append(h)

    def __exit__(self, *exc: object) -> None:
        for h in self._prefect_handlers:
            h.removeFilter(self._drop)
        self._prefect_handlers.clear()
        log.removeHandler(self._handler)
        for h in self._saved["handlers"]:
            log.addHandler(h)
        log.setLevel(self._saved["level"])
        log.propagate = self._saved["propagate"]
        warnings.showwarning = self._saved["showwarning"]
        logging.getLogger("distributed").setLevel(self._saved["distributed"])

    @staticmethod
    def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                      file: Any = None, line: str | None = None) -> None:
        """A Python warning as one WARNING line of the build's log (no source line)."""
        log.warning("%s: %s", category.__name__, message)
