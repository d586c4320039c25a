"""`flightstack replay LOG [--config OVERLAY ...]`: a recorded flight's raw inputs fed back through the stack.

LOG is a flight log base (or its `.inputs.bin`, flightstack/io/inputs.py). The replay builds the unmodified vehicle
through the composition root (`build_vehicle`) on two stand-ins: a bus that answers every I2C read with the
recorded bytes (in order; writes go nowhere) and a clock that jumps from deadline to deadline and, before each,
hands the mocap receiver the datagrams the recorded drains read, at their recorded times. The estimator, the
supervisor, the controllers, the allocation and the drivers' decoding run as they did, faster than real time.

With the recorded configuration every tick's outputs (estimates, sliding variables, U, thrusts, pulses, failsafe
and action) are compared with the recorded ones bit for bit: "identical", or the first tick that differs. With
overlays (changed gains, say) the replay reports where and how the flight would have differed: the first
divergence, the largest differences in attitude and pulses, when the allocation would first have saturated, and
the failsafes it would have raised.

Open loop by nature: the inputs are what the vehicle sensed while it flew the *recorded* commands. A change that
would have moved the vehicle differently cannot change what the sensors said, so after the first divergence the
replay shows what the changed code would have commanded given the recorded motion, not the flight it would have
flown. A flight flown from a ground station (its commands are not recorded yet) is refused.
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import sys
from pathlib import Path
from typing import Any

from flightstack.io.inputs import (SUFFIX, Recording, RecordingError, load_inputs, tick_fields, tick_outputs,
                                   tick_record)


class ReplayDiverged(RuntimeError):
    """The replayed code asked for an input the recording does not have at this point."""


class ReplayBus:
    """The I2C bus of a replay: reads return the recorded bytes in order (a recorded failure raises its OSError);
    writes are accepted and dropped."""

    def __init__(self, reads: list[tuple[int, int, bytes | None, int]]) -> None:
        self._reads = reads
        self.i = 0

    def _next(self, addr: int, reg: int) -> bytes:
        if self.i >= len(self._reads):
            raise ReplayDiverged(f"I2C read {self.i + 1} of 0x{addr:02X}/0x{reg:02X}: the recording has no more")
        a, r, data, err = self._reads[self.i]
        self.i += 1
        if (a, r) != (addr, reg):
            raise ReplayDiverged(f"I2C read {self.i}: the code read 0x{addr:02X}/0x{reg:02X}, the recording has "
                                 f"0x{a:02X}/0x{r:02X}")
        if data is None:
            raise OSError(err, os.strerror(err))
        return data

    def read_byte_data(self, i2c_addr: int, register: int, *args: Any) -> int:
        return self._next(i2c_addr, register)[0]

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, *args: Any) -> list[int]:
        return list(self._next(i2c_addr, register))

    def write_byte_data(self, *args: Any) -> None:
        return None

    def write_i2c_block_data(self, *args: Any) -> None:
        return None

    def i2c_rdwr(self, *args: Any) -> None:
        return None

    def close(self) -> None:
        return None


class ReplayClock:
    """The clock of a replay (the lockstep clock's semantics): `wait_until` feeds the recorded mocap drains due by
    the deadline to `receiver.handle` at their own times, then stands at the deadline."""

    def __init__(self, mocap: list[tuple[float, bytes, tuple[str, int]]]) -> None:
        self._events = mocap
        self._i = 0
        self._t_ns = 0
        self.receiver: Any = None
        self.timing = "not measured (replay)"

    def now_ns(self) -> int:
        return self._t_ns

    def now_s(self) -> float:
        return self._t_ns * 1e-9

    def wait_until(self, deadline_ns: int, poll: Any = None) -> None:
        events, receiver = self._events, self.receiver
        while self._i < len(events) and receiver is not None:
            now_s, datagram, addr = events[self._i]
            t_ns = round(now_s * 1e9)
            if t_ns > deadline_ns:
                break
            self._i += 1
            self._t_ns = max(self._t_ns, t_ns)
            receiver.handle(now_s, datagram, addr)
        self._t_ns = max(self._t_ns, deadline_ns)

    def sleep(self, seconds: float) -> None:
        self.wait_until(self._t_ns + int(round(seconds * 1e9)))


def _pack(values: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)


class Comparison:
    """Tick-by-tick comparison of the replayed outputs with the recorded ones."""

    def __init__(self, recorded: list[tuple[str, tuple[float, ...]]]) -> None:
        self.recorded = recorded
        self.k = 0
        self.differing = 0
        self.first: tuple[float, str, str] | None = None  # (t, loop, field) of the first difference
        self.max_diff: dict[str, float] = {}
        self.saturated_first: dict[str, float | None] = {"recorded": None, "replayed": None}
        self.failsafes: dict[str, list[tuple[float, int]]] = {"recorded": [], "replayed": []}
        self._last_fs = {"recorded": 0, "replayed": 0}
        self._names: dict[str, list[str]] = {}

    def on_tick(self, loop: str, record: Any) -> None:
        out = tick_outputs(record)
        if self.k >= len(self.recorded):
            self.k += 1
            return
        rec_loop, rec = self.recorded[self.k]
        self.k += 1
        names = self._names.get(loop)
        if names is None:
            names = self._names[loop] = tick_fields(record)
        self._events(loop, names, rec, "recorded")
        self._events(loop, names, out, "replayed")
        if rec_loop == loop and _pack(rec) == _pack(out):
            return
        self.differing += 1
        for name, a, b in zip(names, rec, out):
            if _pack((a,)) != _pack((b,)):
                if self.first is None:
                    self.first = (out[names.index("t_s")] if "t_s" in names else math.nan, loop, name)
                if math.isfinite(a) and math.isfinite(b):
                    key = f"{loop}.{_family(name)}"
                    self.max_diff[key] = max(self.max_diff.get(key, 0.0), abs(a - b))

    def _events(self, loop: str, names: list[str], values: tuple[float, ...], which: str) -> None:
        if loop != "attitude":
            return
        t = values[names.index("t_s")]
        if self.saturated_first[which] is None and values[names.index("saturated")] == 1.0 and \
                values[names.index("armed")] == 1.0:
            self.saturated_first[which] = t
        fs = int(values[names.index("failsafe")])
        if fs != self._last_fs[which]:
            self._last_fs[which] = fs
            self.failsafes[which].append((t, fs))


def _family(name: str) -> str:
    """'axes.0.s' -> 'axes.s' (a field across the three axes), 'pulses_us.2' -> 'pulses_us'."""
    return ".".join(p for p in name.split(".") if not p.isdigit())


def replay(rec: Recording, cfg: Any) -> tuple[Comparison, Any]:
    """Fly the recording through a vehicle built from cfg; returns the comparison and the vehicle."""
    from flightstack.runtime.build import build_vehicle
    from flightstack.setpoints.missions import BUILTIN, builtin_mission

    mission_name = rec.header.get("mission")
    if mission_name not in BUILTIN:
        raise RecordingError(f"mission {mission_name!r}: only the built-in missions {list(BUILTIN)} replay (a "
                             "ground station's commands are not recorded)")
    clock = ReplayClock(rec.mocap)
    stack = build_vehicle(cfg, ReplayBus(rec.reads), clock, builtin_mission(mission_name), mocap_port=0,
                          log=lambda text: None, auto_arm=True)
    cmp = Comparison(rec.ticks)
    stack.start()
    clock.receiver = stack.mocap
    n = len(rec.ticks)

    def on_tick(task: Any) -> None:
        snap = stack.snapshot
        cmp.on_tick(snap.loop, tick_record(snap))

    commands = list(rec.commands)

    def should_stop() -> bool:
        while commands and commands[0][0] <= cmp.k:  # the recorded commands, between the same two ticks
            _, name, arg = commands.pop(0)
            if name != "request_landing":
                raise RecordingError(f"command {name!r}: not one the replay knows")
            stack.request_landing(arg)
        return cmp.k >= n

    stack.run(should_stop, on_tick)  # ends in the stack's shutdown (disarmed pulses, to nowhere)
    return cmp, stack


def inputs_path(log: str) -> Path:
    p = Path(log)
    return p if p.name.endswith(SUFFIX) else Path(str(p) + SUFFIX)


def cmd_replay(args: argparse.Namespace) -> int:
    from flightstack.config.loader import load_docs, read_yaml
    from flightstack.supervise.failsafe import Failsafe

    path = inputs_path(args.log)
    if not path.exists():
        print(f"error: {path}: no inputs recording (fly with --log DIR to record one)", file=sys.stderr)
        return 1
    try:
        rec = load_inputs(path)
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    docs: list[tuple[Any, Any]] = [(f"{path} (recorded configuration)", rec.header["config"])]
    docs += [(f, read_yaml(f)) for f in args.config or ()]
    cfg = load_docs(docs)
    try:
        cmp, _ = replay(rec, cfg)
    except (RecordingError, ReplayDiverged) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    n = len(rec.ticks)
    print(f"replayed {min(cmp.k, n)} of {n} ticks ({rec.end_s:.2f} s) from {path}")
    if cmp.differing == 0:
        print("identical: every tick's outputs bit for bit (estimates, sliding variables, U, pulses, failsafes)")
        return 0
    t, loop, name = cmp.first
    print(f"different: {cmp.differing} ticks; the first at {t:.3f} s ({loop} loop, {name})")
    for key in sorted(cmp.max_diff):
        print(f"  largest difference in {key}: {cmp.max_diff[key]:.6g}")
    for which in ("recorded", "replayed"):
        sat = cmp.saturated_first[which]
        fss = ", ".join(f"{Failsafe(f).name} at {t_:.2f} s" for t_, f in cmp.failsafes[which] if f) or "none"
        print(f"  {which}: allocation first saturated {'never' if sat is None else f'at {sat:.2f} s'}; "
              f"failsafes {fss}")
    print("  (open loop: the replay feeds what the vehicle sensed flying the recorded commands)")
    return 3 if args.check else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="feed a recorded flight's raw inputs through the stack; identical or the "
                                      "differences a changed configuration makes")
    p.add_argument("log", metavar="LOG", help="the flight log base (or its .inputs.bin)")
    p.add_argument("--config", action="append", metavar="OVERLAY",
                   help="YAML overlay on the recorded configuration (repeatable)")
    p.add_argument("--check", action="store_true", help="exit 3 if the replay differs from the recording")
    p.set_defaults(func=cmd_replay)
