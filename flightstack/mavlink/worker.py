"""A worker process for the parameter pipeline: the loader's validation (`from_dict`, milliseconds of pure Python)
and the overlay's fsync run here, so the flight loop never waits for the interpreter lock while they do.

A thread would share the GIL: while it computes, the control thread can wait up to the interpreter's switch
interval (5 ms, a whole attitude period) each time it wakes. `multiprocessing` would re-import the caller's
`__main__` in the child (spawn), or fork a process that runs other threads; this worker is a plain
`python -m flightstack.mavlink.worker` child instead, fed length-prefixed pickles on its stdin and answering on its
stdout. In the parent, one helper thread does the blocking pipe I/O (it holds the GIL only to pickle a few kB).

`ProcessWorker.submit(fn, *args)` has the `concurrent.futures.Executor` signature for the functions it knows
(`params.validate_data`, `params.save_overlay`, `signing.save_state`); a dead worker fails its futures with
`BrokenExecutor`. A future completes only after the function returned in the child, so for the two savers it
means "fsync'd and renamed": the endpoint confirms a parameter set (PARAM_VALUE) only then.
"""

from __future__ import annotations

import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
from collections.abc import Callable
from concurrent.futures import BrokenExecutor, Future
from pathlib import Path
from typing import Any, BinaryIO

_LEN = struct.Struct("<I")


def _ops() -> dict[str, Callable[..., Any]]:
    from flightstack.mavlink.params import save_overlay, validate_data
    from flightstack.mavlink.signing import save_state

    return {"validate_data": validate_data, "save_overlay": save_overlay, "save_state": save_state}


def _read_frame(f: BinaryIO) -> Any:
    head = f.read(_LEN.size)
    if len(head) < _LEN.size:
        raise EOFError
    n = _LEN.unpack(head)[0]
    body = f.read(n)
    if len(body) < n:
        raise EOFError
    return pickle.loads(body)


def _write_frame(f: BinaryIO, obj: Any) -> None:
    body = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    f.write(_LEN.pack(len(body)) + body)
    f.flush()


def main() -> int:
    """The child: answer (op, args) requests until stdin closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the flight process's business
    try:  # a child inherits SCHED_FIFO if started after the parent's real-time setup: never compete with the loop
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.nice(5)  # below the flight process
    except OSError:
        pass
    ops = _ops()
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    while True:
        try:
            op, args = _read_frame(stdin)
        except EOFError:
            return 0
        try:
            reply = ("ok", ops[op](*args))
        except Exception as exc:  # noqa: BLE001  sent back to the caller's future, which raises it there
            reply = ("err", f"{type(exc).__name__}: {exc}")
        _write_frame(stdout, reply)


class WorkerError(Exception):
    """An operation failed inside the worker (the message carries the original exception's type and text)."""


class ProcessWorker:
    """The parent's side: submit known functions, get futures. Start with `start()`, stop with `shutdown()`."""

    def __init__(self) -> None:
        self._proc: subprocess.Popen | None = None
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._broken = False

    def start(self) -> None:
        root = str(Path(__file__).resolve().parents[2])  # the folder that holds the flightstack package
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self._proc = subprocess.Popen([sys.executable, "-m", "flightstack.mavlink.worker"], stdin=subprocess.PIPE,
                                      stdout=subprocess.PIPE, env=env, close_fds=True)
        self._thread = threading.Thread(target=self._run, name="mavlink-param-worker", daemon=True)
        self._thread.start()

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        fut: Future = Future()
        if self._broken or self._proc is None:
            fut.set_exception(BrokenExecutor("parameter worker process is not running"))
            return fut
        self._jobs.put((fut, fn.__name__, args))
        return fut

    def _run(self) -> None:
        proc = self._proc
        assert proc is not None and proc.stdin is not None and proc.stdout is not None
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fut, op, args = job
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                _write_frame(proc.stdin, (op, args))
                status, value = _read_frame(proc.stdout)
            except (OSError, EOFError, pickle.PickleError) as exc:
                self._broken = True
                fut.set_exception(BrokenExecutor(f"parameter worker process died ({exc!r})"))
                self._fail_pending()
                return
            if status == "ok":
                fut.set_result(value)
            else:
                fut.set_exception(WorkerError(value))

    def _fail_pending(self) -> None:
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            if job is not None:
                job[0].set_exception(BrokenExecutor("parameter worker process died"))

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        """Finish the queued jobs (or cancel them), then end the child."""
        if cancel_futures:
            while True:
                try:
                    job = self._jobs.get_nowait()
                except queue.Empty:
                    break
                if job is not None:
                    job[0].cancel()
        self._jobs.put(None)
        if self._thread is not None and wait:
            self._thread.join(10.0)
        proc = self._proc
        if proc is not None:
            if proc.stdin is not None:
                try:
                    proc.stdin.close()
                except OSError:
                    pass
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            if proc.stdout is not None:
                proc.stdout.close()
        self._proc = None


if __name__ == "__main__":
    sys.exit(main())
