"""Wall time with JAX's compilation taken out: :class:`CompileClock`.

A training call such as brax's ``ppo.train`` traces and compiles its programs the first time it runs
them, inside the call. To report the time spent training apart from the time spent compiling,
:class:`CompileClock` listens to the time spans JAX records for each compilation
(``jax.monitoring``: tracing to a jaxpr, lowering to MLIR, the backend compile) and measures the
*union* of those spans inside the clock, so nested spans (a trace inside a trace) count once.
Stretches that should count as neither (an evaluation run between training epochs) are marked
with :meth:`CompileClock.excluded`; compilations inside them count there, not as compile time.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Iterator

from jax import monitoring

__all__ = ["COMPILE_EVENTS", "CompileClock"]

#: The ``jax.monitoring`` events whose time spans :class:`CompileClock` counts as compilation.
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)

_lock = threading.Lock()
_clocks: list["CompileClock"] = []
_registered = False


def _listener(event: str, start: float, end: float, **kwargs) -> None:
    if event in COMPILE_EVENTS:
        with _lock:
            for clock in _clocks:
                clock._spans.append((start, end))


def _length(spans: list[tuple[float, float]], t0: float, t1: float) -> float:
    """Seconds of ``[t0, t1]`` covered by the union of ``spans``."""
    total, cur = 0.0, None
    for a, b in sorted((max(a, t0), min(b, t1)) for a, b in spans if b > t0 and a < t1):
        if cur is None or a > cur[1]:
            if cur is not None:
                total += cur[1] - cur[0]
            cur = [a, b]
        else:
            cur[1] = max(cur[1], b)
    return total + (cur[1] - cur[0] if cur is not None else 0.0)


class CompileClock:
    """A stopwatch that splits its wall time into compiling, excluded and the rest.

    Use as a context manager::

        with CompileClock() as clock:
            train(...)  # compiles, then runs
        clock.compile_s, clock.excluded_s, clock.run_s  # seconds; they add up to clock.wall_s

    Inside, :meth:`excluded` marks a stretch that is neither compile nor run time (an evaluation
    between epochs); :meth:`split` gives the same three numbers up to the present moment.
    Times are ``time.time()`` seconds, the clock JAX stamps its spans with.
    """

    def __init__(self) -> None:
        self._spans: list[tuple[float, float]] = []
        self._excluded: list[tuple[float, float]] = []
        self._t0: float | None = None
        self._t1: float | None = None

    def __enter__(self) -> "CompileClock":
        global _registered
        with _lock:
            if not _registered:
                monitoring.register_event_time_span_listener(_listener)
                _registered = True
            _clocks.append(self)
        self._t0 = time.time()
        return self

    def __exit__(self, *exc) -> None:
        self._t1 = time.time()
        with _lock:
            _clocks.remove(self)

    @contextlib.contextmanager
    def excluded(self) -> Iterator[None]:
        """Time inside this block counts as excluded (its compilations too)."""
        a = time.time()
        try:
            yield
        finally:
            self._excluded.append((a, time.time()))

    def split(self, at: float | None = None) -> dict:
        """``{"wall_s", "compile_s", "excluded_s", "run_s"}`` from the start to ``at`` (default: now, or the end)."""
        if self._t0 is None:
            raise RuntimeError("CompileClock: not started (use it as a context manager)")
        t1 = at if at is not None else (self._t1 if self._t1 is not None else time.time())
        with _lock:
            spans = list(self._spans)
        wall = t1 - self._t0
        excluded = _length(self._excluded, self._t0, t1)
        compile_s = _length(spans + self._excluded, self._t0, t1) - excluded
        return {"wall_s": wall, "compile_s": compile_s, "excluded_s": excluded, "run_s": wall - compile_s - excluded}

    @property
    def wall_s(self) -> float:
        return self.split()["wall_s"]

    @property
    def compile_s(self) -> float:
        return self.split()["compile_s"]

    @property
    def excluded_s(self) -> float:
        return self.split()["excluded_s"]

    @property
    def run_s(self) -> float:
        return self.split()["run_s"]
