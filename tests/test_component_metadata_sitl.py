"""Parameter metadata the way QGroundControl reads it (issue 15): REQUEST_MESSAGE(COMPONENT_METADATA) -> the
general file's mftp:// URI and CRC; then MAVLink FTP as QGC's FTPManager does it (OpenFileRO, BurstReadFile of 239
bytes re-requested after each burst_complete until NAK EOF, ResetSessions), first the general file, then the
parameter file it lists. Played by a pymavlink client in lockstep SITL; a real pymavlink mavftp client reads the same
files in real time (slow)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from flightstack.config import load_config
from flightstack.config.param_metadata import param_metadata, qgc_json
from flightstack.mavlink import mavlink as M
from flightstack.mavlink.endpoint import attach_endpoint
from flightstack.mavlink.ftp import px4_crc
from flightstack.setpoints.ground_station import GcsMission
from sim.sitl import Sitl
from sim.world.scripted_gcs import ScriptedGcs

QUAD = Path(__file__).resolve().parents[1] / "config" / "quad.yaml"


class QgcFtp:
    """QGC's download of one file: OpenFileRO on session 0, then bursts of 239 from the next offset, until EOF."""

    def __init__(self, g: ScriptedGcs, path: str):
        self.g, self.path, self.seq = g, path, 0
        self.data = bytearray()
        self.size: int | None = None
        self.done = False
        self.naks: list[int] = []
        self._send(4, 0, path.encode())

    def _send(self, opcode: int, offset: int, data: bytes = b"", size: int | None = None) -> None:
        payload = bytearray(251)
        struct.pack_into("<HBBBBBBI", payload, 0, self.seq, 0, opcode, len(data) if size is None else size, 0, 0,
                         0, offset)
        payload[12:12 + len(data)] = data
        self.g.send(M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload)))

    def on_reply(self, msg) -> None:
        raw = bytes(msg.payload)
        seq, session, opcode, size, req, burst_complete, _, offset = struct.unpack_from("<HBBBBBBI", raw, 0)
        assert msg.target_system == 255 and msg.target_component == 190 and session == 0
        self.seq = seq + 1
        if opcode == 129:
            self.naks.append(raw[12])
            if req == 15 and raw[12] == 6:  # EOF: the download is complete
                self._send(2, 0)  # ResetSessions, as QGC ends every download
                self.done = True
            return
        if req == 4:
            assert size == 4
            self.size = struct.unpack_from("<I", raw, 12)[0]
            self._send(15, 0, size=239)
        elif req == 15:
            assert offset == len(self.data)  # consecutive, in order
            self.data += raw[12:12 + size]
            if burst_complete:
                self._send(15, len(self.data), size=239)


def test_qgc_reads_the_parameter_metadata_over_component_metadata_and_ftp():
    cfg = load_config(QUAD)
    sitl = Sitl(cfg, GcsMission.from_config(cfg), seed=1)
    g = ScriptedGcs()
    ep = attach_endpoint(sitl.stack, cfg, links=[f"udpout:127.0.0.1:{g.port}"], overlay_path=None,
                         param_worker="inline")
    sitl.hooks.append(ep.on_tick)
    g.attach(sitl, ep)
    g.collect("COMPONENT_METADATA", "FILE_TRANSFER_PROTOCOL", "AUTOPILOT_VERSION")
    state: dict = {"ftp": None, "files": {}, "seen": 0}

    def script(gg: ScriptedGcs, t: float) -> None:
        replies = gg.collected["FILE_TRANSFER_PROTOCOL"]
        ftp = state["ftp"]
        for _, m in replies[state["seen"]:]:
            if ftp is not None and not ftp.done:
                ftp.on_reply(m)
        state["seen"] = len(replies)
        if ftp is not None and ftp.done and ftp.path not in state["files"]:
            state["files"][ftp.path] = bytes(ftp.data)
            if ftp.path.endswith("general.json"):
                uri = json.loads(ftp.data)["metadataTypes"][0]["uri"]
                state["ftp"] = QgcFtp(gg, "/" + uri[len("mftp://"):])  # QGC keeps one slash
        if ftp is None and gg.collected["COMPONENT_METADATA"]:
            uri = gg.collected["COMPONENT_METADATA"][0][1].uri
            state["ftp"] = QgcFtp(gg, "/" + uri[len("mftp://"):])
    g.every_tick(script)
    g.at(2.5, lambda gg, t: gg.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    g.at(2.6, lambda gg, t: gg.command(M.MAV_CMD_REQUEST_MESSAGE, 397))
    g.at(2.7, lambda gg, t: gg.command(M.MAV_CMD_REQUEST_MESSAGE, 395))
    try:
        sitl.run(duration_s=2.0)
    finally:
        ep.close()
        g.close()
    av = g.collected["AUTOPILOT_VERSION"][0][1]
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    assert g.results(M.MAV_CMD_REQUEST_MESSAGE) == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED,
                                                   M.MAV_RESULT_UNSUPPORTED]
    cm = g.collected["COMPONENT_METADATA"][0][1]
    general = state["files"]["/etc/flightstack/general.json"]
    assert cm.file_crc == px4_crc(general) != 0 and cm.uri == "mftp://etc/flightstack/general.json"
    gdoc = json.loads(general)
    assert gdoc["version"] == 1 and gdoc["metadataTypes"][0]["type"] == 1  # PARAMETER
    params = state["files"]["/etc/flightstack/parameters.json"]
    assert gdoc["metadataTypes"][0]["fileCrc"] == px4_crc(params)  # QGC skips an entry without fileCrc
    assert json.loads(params) == qgc_json(param_metadata(cfg))
    assert len(params) > 239 * 16  # more than one burst: the re-requests after burst_complete were exercised


def test_mavproxys_parameter_file_is_refused_at_once_and_writes_are_refused():
    from flightstack.mavlink.ftp import FtpServer

    srv = FtpServer({"etc/a.json": b"x" * 10})

    def req(op: int, data: bytes = b"", seq: int = 1, offset: int = 0, size: int | None = None) -> tuple:
        p = bytearray(251)
        struct.pack_into("<HBBBBBBI", p, 0, seq, 3, op, len(data) if size is None else size, 0, 0, 0, offset)
        p[12:12 + len(data)] = data
        r = bytes(srv.handle(bytes(p), (255, 190))[0])
        return struct.unpack_from("<HBBBBBBI", r, 0) + (r[12:],)

    nak = req(4, b"@PARAM/param.pck?withdefaults=1")
    assert nak[2] == 129 and nak[8][0] == 10 and nak[0] == 2 and nak[1] == 3  # FileNotFound, seq + 1, session
    assert req(6, b"/etc/new", seq=5)[8][0] == 7  # CreateFile: a read-only server
    ok = req(4, b"/etc/a.json\0", seq=7)
    assert ok[2] == 128 and ok[3] == 4 and struct.unpack("<I", ok[8][:4])[0] == 10
    assert req(5, seq=9, offset=10, size=80)[8][0] == 6  # ReadFile at the end: EOF
    assert req(4, b"/etc/a.json\0", seq=7)[0] == 8  # a resend gets the same answer again


@pytest.mark.slow
def test_pymavlinks_mavftp_client_reads_the_metadata_files_in_real_time(tmp_path):
    """A real FTP client (pymavlink's mavftp, which MAVProxy's ftp module is built on) against `flightstack`'s
    real-time SITL: the general file and the parameter file read whole, byte for byte, and a CRC request."""
    import socket

    from pymavlink import mavftp, mavutil

    from flightstack.mavlink.ftp import GENERAL_PATH, PARAMS_PATH
    from sim.sitl_mavlink import SitlMavlink

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    cfg = load_config(QUAD)
    sitl = SitlMavlink(cfg, [f"udpout:127.0.0.1:{port}"], overlay_path=None)
    master = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                        dialect="development")
    sitl.start()
    try:
        assert master.wait_heartbeat(timeout=20) is not None
        files = sitl.endpoint.metadata_files
        ftp = mavftp.MAVFTP(master, 1, 1)
        for path in (GENERAL_PATH, PARAMS_PATH):
            got = None
            for _ in range(3):  # a loaded machine may drop a burst: the client retries, so may the test
                got = ftp.read("/" + path, len(files[path]))
                if got is not None:
                    break
            assert got == files[path], path
        crc = ftp.cmd_crc(["/" + PARAMS_PATH])
        assert crc.error_code == 0
    finally:
        master.close()
        sitl.stop()
