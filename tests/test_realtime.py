"""apply_realtime: each step tried separately; refusals become warnings with the errno and the fix.

The OS calls are injected (a fake kernel), so both the granted and the refused paths run in any process."""

from __future__ import annotations

import errno
import gc
import os

import pytest

from flightstack.runtime.realtime import (
    LOCKED_THREAD_STACK_BYTES,
    MCL_CURRENT,
    MCL_FUTURE,
    STATUSTEXT_MAX_CHARS,
    RealtimeOps,
    apply_realtime,
    freeze_gc_after_warmup,
    restore_realtime,
)

SCHED_OTHER, SCHED_FIFO = os.SCHED_OTHER, os.SCHED_FIFO


class FakeKernel:
    """Per-thread scheduling state and a call log; `refuse` maps a call name to the errno it fails with."""

    def __init__(self, refuse: dict[str, int] | None = None, cpus: frozenset[int] = frozenset({0, 1, 2, 3})):
        self.refuse = refuse or {}
        self.policy, self.priority = SCHED_OTHER, 0
        self.affinity = set(cpus)
        self.cpus = cpus
        self.locked = False
        self.stack = 0
        self.gc_enabled = True
        self.frozen = 0
        self.calls: list[str] = []

    def _maybe_fail(self, name: str) -> None:
        self.calls.append(name)
        if name in self.refuse:
            code = self.refuse[name]
            raise OSError(code, os.strerror(code))

    def sched_setscheduler(self, pid, policy, param):
        assert pid == 0  # the calling thread
        self._maybe_fail("sched_setscheduler")
        self.policy, self.priority = policy, param.sched_priority

    def sched_setaffinity(self, pid, cpus):
        assert pid == 0
        self._maybe_fail("sched_setaffinity")
        if not set(cpus) <= self.cpus:
            raise OSError(errno.EINVAL, os.strerror(errno.EINVAL))
        self.affinity = set(cpus)

    def mlockall(self, flags):
        self._maybe_fail("mlockall")
        assert flags == MCL_CURRENT | MCL_FUTURE
        self.locked = True

    def munlockall(self):
        self._maybe_fail("munlockall")
        self.locked = False

    def stack_size(self, size=0):
        self.calls.append(f"stack_size({size})")
        old, self.stack = self.stack, size
        return old

    def gc_collect(self):
        self.calls.append("gc.collect")
        return 0

    def gc_freeze(self):
        self.calls.append("gc.freeze")
        self.frozen = 1234

    def gc_unfreeze(self):
        self.calls.append("gc.unfreeze")
        self.frozen = 0

    def gc_disable(self):
        self.calls.append("gc.disable")
        self.gc_enabled = False

    def gc_enable(self):
        self.calls.append("gc.enable")
        self.gc_enabled = True

    def ops(self) -> RealtimeOps:
        return RealtimeOps(
            sched_setscheduler=self.sched_setscheduler, sched_getscheduler=lambda pid: self.policy,
            sched_getparam=lambda pid: os.sched_param(self.priority), sched_setaffinity=self.sched_setaffinity,
            sched_getaffinity=lambda pid: set(self.affinity), mlockall=self.mlockall, munlockall=self.munlockall,
            stack_size=self.stack_size, gc_collect=self.gc_collect, gc_freeze=self.gc_freeze,
            gc_unfreeze=self.gc_unfreeze, gc_disable=self.gc_disable, gc_enable=self.gc_enable,
            gc_isenabled=lambda: self.gc_enabled, gc_get_freeze_count=lambda: self.frozen)


def test_granted_every_step_is_reported_as_achieved():
    # GIVEN a kernel that grants everything WHEN FIFO 80 on CPU 3 with locked memory is asked
    k = FakeKernel()
    rep = apply_realtime(80, [3], True, True, ops=k.ops())
    # THEN it is achieved and read back from the kernel, with no warnings
    assert (rep.policy, rep.priority, rep.affinity, rep.memory_locked) == ("SCHED_FIFO", 80, (3,), True)
    assert rep.warnings == [] and rep.ok
    # MCL_FUTURE also locks each new thread's stack (8 MiB by default): the stack size is reduced BEFORE mlockall
    assert k.calls.index(f"stack_size({LOCKED_THREAD_STACK_BYTES})") < k.calls.index("mlockall")
    # the GC is only requested: it is frozen after the warm-up, by a separate call
    assert rep.gc_pending and "gc.freeze" not in k.calls
    assert "SCHED_FIFO 80" in rep.summary() and "memory locked" in rep.summary()
    assert rep.short_summary().startswith("RT FIFO80") and len(rep.short_summary()) <= STATUSTEXT_MAX_CHARS


def test_refusals_are_independent_warnings_naming_errno_and_fix():
    # GIVEN an unprivileged process: FIFO refused (EPERM), CPU 7 does not exist, memlock limit too small (ENOMEM)
    k = FakeKernel(refuse={"sched_setscheduler": errno.EPERM, "mlockall": errno.ENOMEM})
    rep = apply_realtime(80, [7], True, False, ops=k.ops())
    # THEN every step was still tried (one refusal does not skip the others) ...
    assert {"sched_setscheduler", "sched_setaffinity", "mlockall"} <= set(k.calls)
    # ... nothing is claimed that was not obtained ...
    assert rep.policy == "SCHED_OTHER" and not rep.fifo and not rep.memory_locked and rep.affinity == (0, 1, 2, 3)
    # ... and each warning names the step, the errno and the fix
    fifo, aff, mlock = rep.warnings
    assert fifo.startswith("SCHED_FIFO 80 refused") and "EPERM" in fifo and "LimitRTPRIO=" in fifo
    assert "CAP_SYS_NICE" in fifo and "RT_GROUP" in fifo  # with CONFIG_RT_GROUP_SCHED, sched_setscheduler fails with EPERM inside systemd services
    assert "affinity {7}" in aff and "EINVAL" in aff
    assert "mlockall" in mlock and "ENOMEM" in mlock and "LimitMEMLOCK=infinity" in mlock
    assert "refused" in rep.summary() and "NOT locked" in rep.summary()
    short = rep.short_summary()
    assert len(short) <= STATUSTEXT_MAX_CHARS and "EPERM" in short and "mlock!" in short


def test_partial_grant_keeps_what_was_granted():
    # GIVEN FIFO granted but mlockall refused (LimitRTPRIO set, LimitMEMLOCK forgotten)
    k = FakeKernel(refuse={"mlockall": errno.EPERM})
    rep = apply_realtime(50, None, True, False, ops=k.ops())
    assert rep.fifo and rep.priority == 50 and not rep.memory_locked
    assert len(rep.warnings) == 1 and "LimitMEMLOCK=infinity" in rep.warnings[0]


def test_nothing_requested_calls_nothing():
    k = FakeKernel()
    rep = apply_realtime(None, None, False, False, ops=k.ops())
    assert not any(c.startswith(("sched_set", "mlock", "stack_size")) for c in k.calls)
    assert rep.warnings == [] and rep.policy == "SCHED_OTHER"


@pytest.mark.parametrize("prio", [0, 100, -1])
def test_priority_outside_1_99_is_a_caller_error(prio):
    # Linux SCHED_FIFO priorities are 1..99
    k = FakeKernel()
    with pytest.raises(ValueError):
        apply_realtime(prio, None, False, False, ops=k.ops())
    assert k.calls == []


def test_freeze_gc_after_warmup_order_and_restore():
    # GIVEN a granted set-up WHEN the GC is frozen after the warm-up
    k = FakeKernel()
    rep = apply_realtime(80, [3], True, True, ops=k.ops())
    k.calls.clear()
    frozen = freeze_gc_after_warmup(rep, ops=k.ops())
    # THEN collect -> freeze -> disable (gc.freeze moves what exists to a permanent generation), recorded in the report
    assert k.calls == ["gc.collect", "gc.freeze", "gc.disable"]
    assert frozen == 1234 and rep.gc_frozen and not rep.gc_pending and "GC frozen" in rep.summary()
    # WHEN restored THEN the thread is back to SCHED_OTHER on all CPUs, memory unlocked, GC on, stack size back
    assert restore_realtime(rep, ops=k.ops()) == []
    assert (k.policy, k.affinity, k.locked, k.gc_enabled, k.stack) == (SCHED_OTHER, {0, 1, 2, 3}, False, True, 0)


def test_real_gc_freeze_and_restore_in_this_process():
    # The real gc module: frozen objects move to the permanent generation and the collector is off, then back.
    was_enabled = gc.isenabled()
    rep = apply_realtime(None, None, False, True)
    try:
        n = freeze_gc_after_warmup(rep)
        assert n > 0 and gc.get_freeze_count() > 0 and not gc.isenabled()
    finally:
        restore_realtime(rep)
    assert gc.get_freeze_count() == 0 and gc.isenabled() == was_enabled


def test_real_fifo_either_granted_or_explained_then_restored():
    # Root in a container may get SCHED_FIFO, a normal user does not: both outcomes must be reported truthfully.
    before = os.sched_getscheduler(0)
    rep = apply_realtime(1, None, False, False)
    try:
        if rep.fifo:
            assert os.sched_getscheduler(0) == SCHED_FIFO and rep.warnings == []
        else:
            assert os.sched_getscheduler(0) == before and "SCHED_FIFO 1 refused" in rep.warnings[0]
    finally:
        restore_realtime(rep)
    assert os.sched_getscheduler(0) == before
