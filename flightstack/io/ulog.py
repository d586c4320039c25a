"""Offline export of a flight log (flightstack/io/flightlog.py) to PX4's ULog format (version 1), the format
pyulog, PlotJuggler and PX4 Flight Review read. Nothing here runs on the flight path: the Pi writes the cheap
fixed-record log, `flightstack log export --ulog` converts it afterwards.

The file (ULog spec, "ULog File Format" in the PX4 developer guide; all integers little-endian)
-----------------------------------------------------------------------------------------------
Header, 16 bytes: the magic ``55 4c 6f 67 01 12 35``, the version byte 1, uint64 start time [us].
Then messages, each ``uint16 msg_size`` (bytes after this 3-byte header), ``uint8 msg_type``, payload:

``B`` flag bits (first message): 8 compat flag bytes, 8 incompat flag bytes, 3 uint64 appended offsets (all 0).
``I`` information: uint8 key length, key ``"<type> <name>"`` (e.g. ``char[11] sys_name``), the value's bytes.
``P`` parameter: the same layout; type ``float`` or ``int32_t`` (the only two ULog parameter types).
``F`` format: ``"<topic>:<type> <field>;<type> <field>;..."``; the first field is ``uint64_t timestamp`` [us].
``A`` subscription: uint8 multi id, uint16 msg id, the topic's name.
``D`` data: uint16 msg id, then the fields packed in format order without padding.
``L`` logged string: uint8 level (ASCII '0' emergency .. '7' debug, as syslog), uint64 timestamp [us], text.

What the export holds
---------------------
- One topic per loop of the flight log: ``attitude`` (one sample per attitude tick) and ``position`` (per
  position tick), every column as a ``double`` field under its flight-log name (``t`` becomes ``timestamp``,
  the stack-clock time in us). ULog has no field units: the units are information messages
  ``char[n] units.<topic>`` = ``"field:unit;field:unit;..."``, the flight log's units (rad, m, m/s, us, ...).
- The same flight under PX4's topic names and frames, so Flight Review and PlotJuggler's PX4 layouts find what
  they expect: ``vehicle_attitude`` (q[4], FRD body in NED), ``vehicle_local_position`` (x, y, z, vx, vy, vz in
  NED [m, m/s]; the flight log is NWU, so y and z change sign), ``actuator_outputs`` (output[16] pulses [us],
  noutputs) and ``vehicle_status`` (arming_state: 1 standby, 2 armed).
- The events (arming, failsafe transitions, landings, faults seen) as logged strings at their times; failsafe
  and refusal lines at WARNING, failures at ERR, the rest at INFO.
- The configuration: every entry of the MAVLink parameter table as a ULog parameter (its MAVLink name, float, or
  int32_t for integer entries), and the whole configuration as JSON in the information ``flightstack_config``.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

MAGIC = b"ULog\x01\x12\x35"
ULOG_VERSION = 1
#: syslog-style levels of a logged string (ASCII digits, as PX4 writes them)
LEVEL_ERR, LEVEL_WARNING, LEVEL_INFO = ord("3"), ord("4"), ord("6")
_PX4_OUTPUTS = 16  # actuator_outputs.output is float[16] in PX4


def event_level(text: str) -> int:
    """The ULog level of an event line: failures ERR, failsafes/refusals/warnings WARNING, the rest INFO."""
    low = text.lower()
    if "error" in low or "failed" in low or "crash" in low:
        return LEVEL_ERR
    if "failsafe" in low or "refused" in low or "warning" in low or "landing" in low:
        return LEVEL_WARNING
    return LEVEL_INFO


class _Writer:
    """ULog messages onto a binary stream."""

    def __init__(self, f: BinaryIO) -> None:
        self.f = f
        self.next_id = 0

    def msg(self, kind: bytes, payload: bytes) -> None:
        if len(payload) > 0xFFFF:
            raise ValueError(f"ULog message {kind!r} of {len(payload)} bytes: at most 65535")
        self.f.write(struct.pack("<HB", len(payload), kind[0]) + payload)

    def info(self, name: str, value: str | int | float) -> None:
        if isinstance(value, str):
            data = value.encode("utf-8")
            key = f"char[{len(data)}] {name}"
        elif isinstance(value, bool) or isinstance(value, int):
            key, data = f"int32_t {name}", struct.pack("<i", int(value))
        else:
            key, data = f"float {name}", struct.pack("<f", float(value))
        k = key.encode("ascii")
        self.msg(b"I", bytes([len(k)]) + k + data)

    def param(self, name: str, value: float, integer: bool) -> None:
        key = (f"int32_t {name}" if integer else f"float {name}").encode("ascii")
        data = struct.pack("<i", int(value)) if integer else struct.pack("<f", float(value))
        self.msg(b"P", bytes([len(key)]) + key + data)

    def format(self, name: str, fields: Sequence[tuple[str, str]]) -> None:
        """The format of a topic; fields: (ulog type, name) after the timestamp. All formats come before the
        first subscription (the subscriptions open the data section)."""
        spec = ";".join(f"{t} {n}" for t, n in (("uint64_t", "timestamp"), *fields)) + ";"
        self.msg(b"F", f"{name}:{spec}".encode("ascii"))

    def subscribe(self, name: str) -> int:
        """Subscribe to a topic (its format written before); returns its msg id."""
        msg_id, self.next_id = self.next_id, self.next_id + 1
        self.msg(b"A", struct.pack("<BH", 0, msg_id) + name.encode("ascii"))
        return msg_id

    def string(self, level: int, t_us: int, text: str) -> None:
        self.msg(b"L", struct.pack("<BQ", level, t_us) + text.encode("utf-8"))


def _timestamps_us(t_s: np.ndarray, t0_s: float) -> np.ndarray:
    """Stack time [s] -> uint64 us since `t0_s` (ULog timestamps are unsigned)."""
    return np.maximum(np.rint((t_s - t0_s) * 1e6), 0).astype("<u8")


def _records(ts: np.ndarray, columns: Sequence[np.ndarray], dtypes: Sequence[str], msg_id: int) -> bytes:
    """All D messages of one topic in one buffer (numpy packs the records; no Python loop per row)."""
    fields = [("size", "<u2"), ("type", "u1"), ("id", "<u2"), ("timestamp", "<u8")]
    fields += [(f"f{i}", dt) for i, dt in enumerate(dtypes)]
    rec = np.zeros(len(ts), dtype=np.dtype(fields))
    rec["size"] = rec.dtype.itemsize - 3
    rec["type"] = ord("D")
    rec["id"] = msg_id
    rec["timestamp"] = ts
    for i, col in enumerate(columns):
        rec[f"f{i}"] = col
    return rec.tobytes()


def _quaternion_ned(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(n, 4) w, x, y, z of the FRD body in NED from ZYX Euler angles of the FLU body in NWU [rad]."""
    r, p, y = roll / 2, -pitch / 2, -yaw / 2  # NWU/FLU -> NED/FRD: roll unchanged, pitch and yaw change sign
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)


def _parameters(w: _Writer, config: Mapping[str, Any]) -> int:
    """The MAVLink parameter table of `config` (a `config_to_dict` mapping) as ULog parameters; their count."""
    from flightstack.config.params_table import build_table, get_path

    n = 0
    for spec in build_table(dict(config)):
        value = spec.encode(get_path(config, spec.path))
        if not math.isfinite(value):
            continue
        w.param(spec.name, value, integer=spec.kind in ("int", "enum"))
        n += 1
    return n


def write_ulog(out: str | Path, header: Mapping[str, Any], log: Mapping[str, np.ndarray],
               events: Iterable[tuple[float, str]] = (), sys_name: str = "flightstack",
               version: str = "") -> dict[str, int]:
    """Write one flight log (its header, the records `load_log` returned, its events (t [s], text)) as a ULog
    file at `out`. Returns counts: {"attitude": rows, "position": rows, "events": n, "parameters": n}."""
    att, pos = log["attitude"], log["position"]
    events = list(events)
    starts = [float(a["t"][0]) for a in (att, pos) if len(a)] + [t for t, _ in events[:1]]
    t0 = min(starts) if starts else 0.0  # ULog timestamps start at 0 with the first record or event
    meta = header.get("meta", {})
    counts = {"attitude": len(att), "position": len(pos), "events": len(events), "parameters": 0}
    with open(out, "wb") as f:
        f.write(MAGIC + bytes([ULOG_VERSION]) + struct.pack("<Q", 0))
        w = _Writer(f)
        w.msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        w.info("sys_name", sys_name)
        w.info("ver_sw", version or "unknown")
        w.info("ver_hw", "SITL" if meta.get("seed") is not None else "RPI")
        w.info("sys_toolchain", "python")
        for stream in ("attitude", "position"):
            s = header["streams"][stream]
            units = ";".join(f"{c}:{u}" for c, u in zip(s["columns"], s["units"]) if c != "t")
            w.info(f"units.{stream}", units)
        if "config" in meta:
            w.info("flightstack_config", json.dumps(meta["config"], separators=(",", ":")))
            counts["parameters"] = _parameters(w, meta["config"])
        names = {s: [c for c in header["streams"][s]["columns"] if c != "t"] for s in ("attitude", "position")}
        formats = {s: [("double", c) for c in names[s]] for s in names}
        formats.update({"vehicle_attitude": [("float[4]", "q")],
                        "actuator_outputs": [("uint32_t", "noutputs"), ("float[16]", "output")],
                        "vehicle_status": [("uint8_t", "arming_state")],
                        "vehicle_local_position": [("float", n) for n in ("x", "y", "z", "vx", "vy", "vz")]})
        for topic, fields in formats.items():
            w.format(topic, fields)
        ids = {topic: w.subscribe(topic) for topic in formats}
        topics = {s: (ids[s], names[s]) for s in names}
        px4 = ids
        for stream, rec in (("attitude", att), ("position", pos)):
            msg_id, names = topics[stream]
            if len(rec):
                f.write(_records(_timestamps_us(rec["t"], t0), [rec[c] for c in names], ["<f8"] * len(names),
                                 msg_id))
        if len(att):
            _px4_attitude(f, att, header["n_motors"], t0, px4)
        if len(pos):
            ts = _timestamps_us(pos["t"], t0)
            cols = [pos["x"], -pos["y"], -pos["z"], pos["vx"], -pos["vy"], -pos["vz"]]
            f.write(_records(ts, cols, ["<f4"] * 6, px4["vehicle_local_position"]))
        for t, text in events:
            w.string(event_level(text), int(_timestamps_us(np.array([t]), t0)[0]), text)
    return counts


def _px4_attitude(f: BinaryIO, att: np.ndarray, n_motors: int, t0: float, ids: Mapping[str, int]) -> None:
    ts = _timestamps_us(att["t"], t0)
    q = _quaternion_ned(att["roll"], att["pitch"], att["yaw"]).astype("<f4")
    f.write(_records(ts, [q], ["(4,)<f4"], ids["vehicle_attitude"]))
    out = np.zeros((len(att), _PX4_OUTPUTS), dtype="<f4")
    for i in range(min(n_motors, _PX4_OUTPUTS)):
        out[:, i] = att[f"pulse{i}_us"]
    f.write(_records(ts, [np.full(len(att), min(n_motors, _PX4_OUTPUTS)), out], ["<u4", "(16,)<f4"],
                     ids["actuator_outputs"]))
    f.write(_records(ts, [np.where(att["armed"] > 0.5, 2, 1)], ["u1"], ids["vehicle_status"]))
