"""Real-time set-up of the flight process on Linux: SCHED_FIFO, CPU affinity, locked memory, frozen GC.

Each step is tried on its own and may fail on its own (SCHED_FIFO needs CAP_SYS_NICE or RLIMIT_RTPRIO, and fails
with EPERM inside a systemd service on a kernel with CONFIG_RT_GROUP_SCHED; mlockall needs RLIMIT_MEMLOCK or
CAP_IPC_LOCK). A refused step does not stop the others
and never stops the flight stack: it becomes a warning that names what was refused, the errno, and the fix
(the systemd unit sets LimitRTPRIO= and LimitMEMLOCK=; an interactive run needs root or CAP_SYS_NICE /
CAP_IPC_LOCK). The result is a `RealtimeReport` for the log, the journal and a MAVLink STATUSTEXT.

When to call what (the runtime shell):
    stack.start()                                # imports done, objects allocated, hardware open
    rt = apply_realtime(80, None, True, True)    # FIFO + mlockall now; the GC is only *requested*
    ... run ~1 s of ticks (warm-up: caches, first-call allocations) ...
    freeze_gc_after_warmup(rt)                   # gc.collect -> gc.freeze -> gc.disable
`restore_realtime(rt)` undoes all of it; the benchmarks and the self-test use it so that a test process (pytest)
does not stay SCHED_FIFO with its memory locked.

The OS calls are injected (`RealtimeOps`) so that the success and the failure paths are both testable without
privileges and without touching the test process.
"""

from __future__ import annotations

import ctypes
import errno as _errno
import gc
import math
import os
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from flightstack.runtime.scheduler import Task

if TYPE_CHECKING:
    from flightstack.runtime.clock import RealClock

DEFAULT_FIFO_PRIORITY = 80  # below the unit's LimitRTPRIO=90 ceiling; Linux RT priorities are 1..99
FIFO_PRIORITY_MIN = 1
FIFO_PRIORITY_MAX = 99
# MCL_FUTURE also locks every new thread's stack (8 MiB by default on Linux), so shrink it first (threading.stack_size).
LOCKED_THREAD_STACK_BYTES = 256 * 1024
MCL_CURRENT = 1  # <sys/mman.h> on arm, arm64 and x86
MCL_FUTURE = 2
STATUSTEXT_MAX_CHARS = 50  # MAVLink STATUSTEXT.text is char[50]

_POLICY_NAMES = {0: "SCHED_OTHER", 1: "SCHED_FIFO", 2: "SCHED_RR", 3: "SCHED_BATCH", 5: "SCHED_IDLE"}


def _libc_call(name: str) -> Callable[..., None]:
    """A libc function through ctypes that raises OSError(errno) when it returns -1."""

    def call(*args: int) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = getattr(libc, name)
        if fn(*args) != 0:
            code = ctypes.get_errno()
            raise OSError(code, os.strerror(code))

    call.__name__ = name
    return call


# Linux-only functions of `os` (None elsewhere) and the libc wrappers: the defaults of RealtimeOps.
_OS_SETSCHEDULER = getattr(os, "sched_setscheduler", None)
_OS_GETSCHEDULER = getattr(os, "sched_getscheduler", None)
_OS_GETPARAM = getattr(os, "sched_getparam", None)
_OS_SETAFFINITY = getattr(os, "sched_setaffinity", None)
_OS_GETAFFINITY = getattr(os, "sched_getaffinity", None)
_MLOCKALL = _libc_call("mlockall")
_MUNLOCKALL = _libc_call("munlockall")


@dataclass(frozen=True)
class RealtimeOps:
    """The OS calls `apply_realtime` makes, injectable for tests. Defaults are the real ones (Linux).

    sched_*: as in `os` (pid 0 = the calling thread on Linux). mlockall(flags) / munlockall() raise OSError on
    failure. stack_size: `threading.stack_size`. gc_*: the `gc` module's functions.
    """

    sched_setscheduler: Callable[[int, int, Any], None] | None = _OS_SETSCHEDULER
    sched_getscheduler: Callable[[int], int] | None = _OS_GETSCHEDULER
    sched_getparam: Callable[[int], Any] | None = _OS_GETPARAM
    sched_setaffinity: Callable[[int, Iterable[int]], None] | None = _OS_SETAFFINITY
    sched_getaffinity: Callable[[int], set[int]] | None = _OS_GETAFFINITY
    mlockall: Callable[[int], None] = _MLOCKALL
    munlockall: Callable[[], None] = _MUNLOCKALL
    stack_size: Callable[..., int] = threading.stack_size
    gc_collect: Callable[[], int] = gc.collect
    gc_freeze: Callable[[], None] = gc.freeze
    gc_unfreeze: Callable[[], None] = gc.unfreeze
    gc_disable: Callable[[], None] = gc.disable
    gc_enable: Callable[[], None] = gc.enable
    gc_isenabled: Callable[[], bool] = gc.isenabled
    gc_get_freeze_count: Callable[[], int] = gc.get_freeze_count


@dataclass
class RealtimeReport:
    """What was asked, what was obtained, and why not (one warning per refused step, with the fix)."""

    # asked
    sched_fifo_priority: int | None
    cpu_affinity: tuple[int, ...] | None
    lock_memory: bool
    freeze_gc: bool
    # obtained
    policy: str = "unknown"  # scheduling policy of the calling thread after the attempt
    priority: int = 0
    affinity: tuple[int, ...] | None = None  # CPUs the thread may run on after the attempt (None: unknown)
    memory_locked: bool = False
    gc_frozen: bool = False
    gc_frozen_objects: int = 0
    warnings: list[str] = field(default_factory=list)
    # what to restore
    previous_policy: int | None = None
    previous_priority: int = 0
    previous_affinity: tuple[int, ...] | None = None
    previous_stack_size: int | None = None
    previous_gc_enabled: bool = True

    @property
    def fifo(self) -> bool:
        return self.policy == "SCHED_FIFO"

    @property
    def gc_pending(self) -> bool:
        """The GC freeze was asked for and `freeze_gc_after_warmup` has not run yet."""
        return self.freeze_gc and not self.gc_frozen

    @property
    def ok(self) -> bool:
        """Everything that was asked for was obtained (the GC freeze counts once it has run)."""
        return not self.warnings

    def summary(self) -> str:
        """One line for the log and the journal."""
        if self.fifo:
            sched = f"SCHED_FIFO {self.priority}"
        elif self.sched_fifo_priority is not None:
            sched = f"{self.policy} (SCHED_FIFO {self.sched_fifo_priority} refused)"
        else:
            sched = self.policy
        parts = [sched]
        if self.affinity is not None:
            cpus = ",".join(str(c) for c in self.affinity)
            bad = self.cpu_affinity is not None and set(self.affinity) != set(self.cpu_affinity)
            parts.append(f"CPUs {cpus}" + (" (pinning refused)" if bad else ""))
        if self.lock_memory:
            parts.append("memory locked" if self.memory_locked else "memory NOT locked")
        if self.freeze_gc:
            parts.append(f"GC frozen ({self.gc_frozen_objects} objects)" if self.gc_frozen else "GC freeze pending")
        text = "realtime: " + ", ".join(parts)
        if self.warnings:
            text += f"; {len(self.warnings)} warning{'s' if len(self.warnings) != 1 else ''}"
        return text

    def short_summary(self) -> str:
        """At most 50 characters (MAVLink STATUSTEXT): e.g. 'RT FIFO80 cpu3 mlock gc' or 'RT OTHER! FIFO80 EPERM'."""
        if self.fifo:
            parts = [f"FIFO{self.priority}"]
        elif self.sched_fifo_priority is not None:
            parts = [f"{self.policy.removeprefix('SCHED_')}! FIFO{self.sched_fifo_priority}"
                     f" {self._refusal('SCHED_FIFO')}".rstrip()]
        else:
            parts = [self.policy.removeprefix("SCHED_")]
        if self.cpu_affinity is not None:
            ok = self.affinity is not None and set(self.affinity) == set(self.cpu_affinity)
            parts.append("cpu" + ",".join(str(c) for c in self.cpu_affinity) + ("" if ok else "!"))
        if self.lock_memory:
            parts.append("mlock" if self.memory_locked else f"mlock! {self._refusal('mlockall')}".rstrip())
        if self.freeze_gc:
            parts.append("gc" if self.gc_frozen else "gc?")
        text = "RT " + " ".join(parts)
        return text if len(text) <= STATUSTEXT_MAX_CHARS else text[: STATUSTEXT_MAX_CHARS - 1] + "~"

    def _refusal(self, step: str) -> str:
        """The errno name recorded in the warning of `step` ('' if none)."""
        for w in self.warnings:
            if w.startswith(step):
                for name in ("EPERM", "EINVAL", "ENOMEM", "EAGAIN", "ESRCH", "ENOSYS"):
                    if f"({name}" in w:
                        return name
        return ""


def _errno_text(exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if code:
        return f"({_errno.errorcode.get(code, '?')} {code}: {os.strerror(code)})"
    return f"({type(exc).__name__}: {exc})"


def _policy_name(policy: int | None) -> str:
    return "unknown" if policy is None else _POLICY_NAMES.get(policy, f"policy {policy}")


def _try_fifo(priority: int, ops: RealtimeOps, report: RealtimeReport) -> None:
    fifo = getattr(os, "SCHED_FIFO", 1)
    param_cls = getattr(os, "sched_param", None)
    if ops.sched_setscheduler is None or param_cls is None:
        report.warnings.append("SCHED_FIFO not attempted: os.sched_setscheduler is not available on this platform")
        return
    try:
        ops.sched_setscheduler(0, fifo, param_cls(priority))  # pid 0 = this thread (Linux)
    except OSError as exc:
        hint = {
            _errno.EPERM: (f"needs CAP_SYS_NICE or RLIMIT_RTPRIO >= {priority}: set LimitRTPRIO={max(priority, 90)} "
                           "in the unit (and do not set RestrictRealtime=), or run as root; if the kernel has "
                           "CONFIG_RT_GROUP_SCHED=y, services get EPERM anyway (zcat /proc/config.gz | grep "
                           "RT_GROUP; give the service an RT budget or use a kernel without it)"),
            _errno.EINVAL: f"priority {priority} is outside {FIFO_PRIORITY_MIN}..{FIFO_PRIORITY_MAX}",
        }.get(exc.errno, "see sched_setscheduler(2)")
        report.warnings.append(f"SCHED_FIFO {priority} refused {_errno_text(exc)}: {hint}. "
                               "Running with the default time-sharing policy: expect more wake-up jitter")


def _try_affinity(cpus: tuple[int, ...], ops: RealtimeOps, report: RealtimeReport) -> None:
    if ops.sched_setaffinity is None:
        report.warnings.append("CPU affinity not attempted: os.sched_setaffinity is not available on this platform")
        return
    try:
        ops.sched_setaffinity(0, set(cpus))
    except OSError as exc:
        hint = {
            _errno.EINVAL: ("those CPUs do not exist or are outside this process's cpuset (check nproc, the unit's "
                            "CPUAffinity=/AllowedCPUs= and the container's cpuset)"),
            _errno.EPERM: "needs CAP_SYS_NICE to change another thread's affinity",
        }.get(exc.errno, "see sched_setaffinity(2)")
        report.warnings.append(f"CPU affinity {{{','.join(map(str, cpus))}}} refused {_errno_text(exc)}: {hint}")


def _try_mlock(ops: RealtimeOps, report: RealtimeReport) -> None:
    try:
        report.previous_stack_size = ops.stack_size(LOCKED_THREAD_STACK_BYTES)
    except (ValueError, RuntimeError) as exc:  # RuntimeError: changing the stack size is unsupported
        report.warnings.append(f"threading.stack_size({LOCKED_THREAD_STACK_BYTES}) refused ({exc}): new threads "
                               "keep 8 MiB stacks, which mlockall(MCL_FUTURE) then locks in RAM")
    try:
        ops.mlockall(MCL_CURRENT | MCL_FUTURE)
    except OSError as exc:
        hint = {
            _errno.ENOMEM: ("RLIMIT_MEMLOCK is smaller than the process: set LimitMEMLOCK=infinity in the unit, or "
                            "give CAP_IPC_LOCK, or run as root (ulimit -l unlimited)"),
            _errno.EPERM: "needs CAP_IPC_LOCK or a non-zero RLIMIT_MEMLOCK: set LimitMEMLOCK=infinity in the unit",
            _errno.EAGAIN: "some memory could not be locked (not enough free RAM?)",
        }.get(exc.errno, "see mlockall(2)")
        report.warnings.append(f"mlockall refused {_errno_text(exc)}: {hint}. Page faults may stall the loop")
        return
    except AttributeError as exc:  # no mlockall in this libc
        report.warnings.append(f"mlockall not available ({exc})")
        return
    report.memory_locked = True


def _read_back(ops: RealtimeOps, report: RealtimeReport) -> None:
    try:
        report.policy = _policy_name(ops.sched_getscheduler(0))
        report.priority = int(ops.sched_getparam(0).sched_priority)
    except (OSError, TypeError, AttributeError):
        report.policy, report.priority = "unknown", 0
    try:
        report.affinity = tuple(sorted(ops.sched_getaffinity(0)))
    except (OSError, TypeError):
        report.affinity = None


def apply_realtime(sched_fifo_priority: int | None, cpu_affinity: list[int] | None, lock_memory: bool,
                   freeze_gc: bool, *, ops: RealtimeOps | None = None) -> RealtimeReport:
    """Try each real-time step separately on the calling thread; never raises for a refused step.

    sched_fifo_priority: SCHED_FIFO priority 1..99 for the calling thread (None: keep the current policy).
    cpu_affinity: CPUs to pin the calling thread to, e.g. [3] with isolcpus=3 (None: keep).
    lock_memory: threading.stack_size(256 KiB), then mlockall(MCL_CURRENT | MCL_FUTURE).
    freeze_gc: record the request; `freeze_gc_after_warmup(report)` does it once the loop has warmed up.
    ops: the OS calls (tests inject fakes). Raises ValueError only for a priority outside 1..99.
    """
    if sched_fifo_priority is not None and not FIFO_PRIORITY_MIN <= sched_fifo_priority <= FIFO_PRIORITY_MAX:
        raise ValueError(f"sched_fifo_priority must be in {FIFO_PRIORITY_MIN}..{FIFO_PRIORITY_MAX}, "
                         f"got {sched_fifo_priority}")
    ops = ops or RealtimeOps()
    report = RealtimeReport(sched_fifo_priority=sched_fifo_priority,
                            cpu_affinity=tuple(cpu_affinity) if cpu_affinity is not None else None,
                            lock_memory=lock_memory, freeze_gc=freeze_gc)
    try:
        report.previous_policy = ops.sched_getscheduler(0)
        report.previous_priority = int(ops.sched_getparam(0).sched_priority)
    except (OSError, TypeError, AttributeError):
        report.previous_policy = None
    try:
        report.previous_affinity = tuple(sorted(ops.sched_getaffinity(0)))
    except (OSError, TypeError):
        report.previous_affinity = None
    report.previous_gc_enabled = bool(ops.gc_isenabled())
    if sched_fifo_priority is not None:
        _try_fifo(sched_fifo_priority, ops, report)
    if report.cpu_affinity is not None:
        _try_affinity(report.cpu_affinity, ops, report)
    if lock_memory:
        _try_mlock(ops, report)
    _read_back(ops, report)
    return report


def freeze_gc_after_warmup(report: RealtimeReport | None = None, *, ops: RealtimeOps | None = None) -> int:
    """gc.collect() -> gc.freeze() -> gc.disable(): no collector pauses in the loop from now on.

    Call it after start-up and a warm-up of the loops. Reference counting still frees memory; only reference
    cycles created from now on leak, so the loops must not create any. Returns the number of frozen objects and
    records it in `report` (if given).
    """
    ops = ops or RealtimeOps()
    ops.gc_collect()
    ops.gc_freeze()
    ops.gc_disable()
    frozen = int(ops.gc_get_freeze_count())
    if report is not None:
        report.gc_frozen = True
        report.gc_frozen_objects = frozen
    return frozen


def restore_realtime(report: RealtimeReport, *, ops: RealtimeOps | None = None) -> list[str]:
    """Undo `apply_realtime` / `freeze_gc_after_warmup` on the calling thread. Returns the steps that failed."""
    ops = ops or RealtimeOps()
    failed: list[str] = []
    if report.gc_frozen:
        ops.gc_unfreeze()
        if report.previous_gc_enabled:
            ops.gc_enable()
        report.gc_frozen = False
    if report.memory_locked:
        try:
            ops.munlockall()
            report.memory_locked = False
        except OSError as exc:
            failed.append(f"munlockall {_errno_text(exc)}")
    if report.previous_stack_size is not None:
        try:
            ops.stack_size(report.previous_stack_size)
        except (ValueError, RuntimeError) as exc:
            failed.append(f"threading.stack_size ({exc})")
    if report.sched_fifo_priority is not None and report.previous_policy is not None and ops.sched_setscheduler:
        try:
            ops.sched_setscheduler(0, report.previous_policy, os.sched_param(report.previous_priority))
        except OSError as exc:
            failed.append(f"sched_setscheduler back to {_policy_name(report.previous_policy)} {_errno_text(exc)}")
    if report.cpu_affinity is not None and report.previous_affinity is not None and ops.sched_setaffinity:
        try:
            ops.sched_setaffinity(0, set(report.previous_affinity))
        except OSError as exc:
            failed.append(f"sched_setaffinity back {_errno_text(exc)}")
    _read_back(ops, report)
    return failed


# ----------------------------------------------------------------------------- measuring a deadline loop
# The bare loop of `flightstack bench jitter` and the timing check of `flightstack selftest` (no simulator).

def _sleep_poll(timeout_s: float) -> None:
    """What `Scheduler.poll` does with no socket registered."""
    if timeout_s > 0.0:
        time.sleep(timeout_s)


def _noop(now_ns: int) -> None:
    return None


def percentiles_us(samples_ns: list[int]) -> dict[str, float]:
    """Exact nearest-rank p50/p99/p99.9, max and mean of durations in ns, reported in µs."""
    n = len(samples_ns)
    if n == 0:
        return {"n": 0, "p50_us": 0.0, "p99_us": 0.0, "p999_us": 0.0, "max_us": 0.0, "mean_us": 0.0}
    s = sorted(samples_ns)

    def rank(q: float) -> float:
        return s[min(n - 1, max(0, math.ceil(q * n) - 1))] * 1e-3

    return {"n": n, "p50_us": round(rank(0.50), 1), "p99_us": round(rank(0.99), 1),
            "p999_us": round(rank(0.999), 1), "max_us": round(s[-1] * 1e-3, 1),
            "mean_us": round(sum(s) / n * 1e-3, 2)}


def deadline_loop(clock: RealClock, rate_hz: float, seconds: float,
                  work: Callable[[int], None] | None = None, record: list[int] | None = None) -> dict[str, Any]:
    """Absolute-deadline loop for `seconds`: wait for deadline k (RealClock.wait_until), then run work(now_ns)
    (nothing for the bare loop). Records every wake-up's lateness and the time work took; skips deadlines that
    are already past when a tick ends, as the scheduler does. record: the lateness samples [ns] are appended to
    it (after the loop), so that windows can be merged."""
    task = Task("loop", rate_hz, _noop)  # only for its exact deadline arithmetic (Fraction period)
    task.arm(clock.now_ns() + task.period_ns)
    end = task.start_ns + int(seconds * 1e9)
    n_max = int(seconds * rate_hz) + 2
    lateness = [0] * n_max  # preallocated: no allocation in the loop
    busy = [0] * n_max
    i = k = skipped = overruns = 0
    now_ns = clock.now_ns
    wait_until = clock.wait_until
    deadline = task.deadline
    while True:
        d = deadline(k)
        if d >= end or i >= n_max:
            break
        wait_until(d, _sleep_poll)
        t = now_ns()
        lateness[i] = t - d
        if work is not None:
            work(t)
        after = now_ns()
        busy[i] = after - t
        i += 1
        k += 1
        if deadline(k) < after:
            overruns += 1
            while deadline(k) < after:
                k += 1
                skipped += 1
    if record is not None:
        record.extend(lateness[:i])
    out: dict[str, Any] = {"ticks": i, "skipped_deadlines": skipped, "deadlines": i + skipped,
                           "overruns": overruns, "lateness_us": percentiles_us(lateness[:i])}
    if work is not None:
        out["work_us"] = percentiles_us(busy[:i])
    return out
