"""Work the endpoint keeps off the control thread: parameter validation and every fsync (the parameter overlay, the
signing state) run in an `Offload`, results are collected on the control thread at the next tick.

Where it runs (`param_worker`): "process" (default: a `worker.ProcessWorker` child; the loader's `from_dict` is
milliseconds of pure Python, and a thread doing it would hold the interpreter lock the loop needs, up to the
switch interval of 5 ms, a whole attitude period, each time the loop wakes), "thread" (shares that lock), or
"inline" (the control thread itself: only for tools and tests).
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Future, ThreadPoolExecutor
from typing import Any

from flightstack.mavlink.common import SEV_WARNING
from flightstack.mavlink.signing import SigningState, save_state
from flightstack.mavlink.worker import ProcessWorker


def make_executor(kind: str) -> Any:
    """'process' (a ProcessWorker, started), 'thread' (a one-thread pool) or 'inline' (None)."""
    if kind == "inline":
        return None
    if kind == "thread":
        return ThreadPoolExecutor(max_workers=1, thread_name_prefix="mavlink-params")
    if kind != "process":
        raise ValueError(f"param_worker {kind!r}: expected 'process', 'thread' or 'inline'")
    worker = ProcessWorker()
    worker.start()
    return worker


class Offload:
    """The executor of the endpoint's blocking work, started on demand (`start`); `inline` while there is none
    (the work then runs on the caller's thread). A worker process that dies is replaced by a thread (`failed`).

    kind: "process", "thread" or "inline". event: the vehicle's event log (says when the worker is replaced)."""

    def __init__(self, kind: str, event: Callable[[str], None]):
        self.kind = kind
        self._event = event
        self.executor: Any = None  # ProcessWorker | ThreadPoolExecutor | None (inline)

    @property
    def inline(self) -> bool:
        return self.executor is None

    def start(self) -> None:
        self.executor = make_executor(self.kind)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self.executor.submit(fn, *args)

    def failed(self, exc: BaseException) -> None:
        """A job failed: if the worker itself is gone, go on with a thread."""
        if isinstance(exc, BrokenExecutor) and self.executor is not None:
            self.executor = make_executor("thread")
            self._event("parameter worker process died: using a thread")

    def shutdown(self) -> bool:
        """Finish the job in progress, cancel the queued ones; False if there was no executor."""
        if self.executor is None:
            return False
        self.executor.shutdown(wait=True, cancel_futures=True)
        self.executor = None
        return True


class SigningCheckpoint:
    """Keeps the persisted signing timestamp (`signing.SigningState`) within half a save period of the newest one:
    one save in flight at a time, in the offload (inline: written here).

    offload: where the save runs. say: a warning for the ground stations (severity, text)."""

    def __init__(self, offload: Offload, say: Callable[[int, str], None]):
        self._offload = offload
        self._say = say
        self.state: SigningState | None = None  # set by the endpoint's open() when signing is on
        self._saving: tuple[int, Future] | None = None

    def tick(self, now: float) -> None:
        sg = self.state
        if sg is None:
            return
        if self._saving is not None:
            ts, fut = self._saving
            if not fut.done():
                sg.due(now)  # the wall-clock refresh goes on
                return
            self._saving = None
            exc = fut.exception()
            if exc is None:
                sg.saved(ts)
            else:
                self._say(SEV_WARNING, f"signing state save failed ({type(exc).__name__}: {exc})")
                self._offload.failed(exc)
        ts = sg.due(now)
        if ts is None or sg.path is None:
            return
        if self._offload.inline:
            try:
                save_state(sg.path, ts, False)
            except OSError as exc:
                self._say(SEV_WARNING, f"signing state save failed ({exc})")
                return
            sg.saved(ts)
            return
        self._saving = (ts, self._offload.submit(save_state, sg.path, ts, False))

    def close(self, event: Callable[[str], None]) -> None:
        """At exit (after the offload's shutdown): the exact final timestamp, marked clean (signing.py)."""
        self._saving = None
        if self.state is not None:
            try:
                self.state.close()
            except OSError as exc:
                event(f"signing state save failed at exit: {exc}")
