"""STATUSTEXT carries ASCII: the clients read the char array as ASCII (pymavlink, hence MAVProxy and scripts,
decode it with errors="replace"), so the stack's units and symbols are folded before they are sent."""

from __future__ import annotations

import socket

import pytest

from flightstack.mavlink import mavlink as M
from flightstack.mavlink.common import SEV_WARNING, EndpointCounters
from flightstack.mavlink.links import Links, ascii_text


@pytest.mark.parametrize("text, want", [
    ("arming refused: loop timing: p99 lateness 6900 µs, 2 overruns",
     b"arming refused: loop timing: p99 lateness 6900 us, 2 overruns"),
    ("tilt 31.2° above 30°", b"tilt 31.2 deg above 30 deg"),
    ("±0.3 m ≤ 5 → hold", b"+/-0.3 m <= 5 -> hold"),
    ("café", b"cafe"),
    ("日本 ok", b"?? ok"),
    ("a\nb\x00c", b"a b c"),
])
def test_texts_are_folded_to_printable_ascii(text: str, want: bytes) -> None:
    assert ascii_text(text) == want


def test_a_unit_in_a_refusal_reaches_a_pymavlink_client_readable_and_whole() -> None:
    """GIVEN a link to a pymavlink reader WHEN a 62-character refusal with "µs" is sent (two chunks of a
    50-byte STATUSTEXT) THEN the reader sees "6900 us" (not replacement characters), the chunks join to the
    text, and each chunk is whole ASCII."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    links = Links([f"udpout:127.0.0.1:{sock.getsockname()[1]}"], EndpointCounters(), ids=(1, 1),
                  gcs_system_ids=frozenset({255}), max_messages_per_tick=8, stranger_messages_per_tick=4,
                  tick_hz=120.0, tlog_path=None, event=lambda text: None)
    links.open(None)
    try:
        text = "arming refused: loop timing: p99 lateness 6900 µs, 2 overruns"
        links.statustext(SEV_WARNING, text)
        parser = M.MAVLink(None)
        got = []
        while len(got) < 2:
            got.extend(parser.parse_buffer(sock.recv(2048)) or ())
    finally:
        links.close()
        sock.close()
    assert [m.chunk_seq for m in got] == [0, 1] and got[0].id == got[1].id != 0
    joined = "".join(m.text for m in got)
    assert joined == text.replace("µ", "u") and "\ufffd" not in joined
