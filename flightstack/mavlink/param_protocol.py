"""The parameter protocol over `params.ParamStore`: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET.

Every parameter is REAL32 (clients disagree on how integers are encoded for a generic autopilot); names are at most
16 characters, and a 16-character id is a truncated longer name, never answered as another parameter. The list goes
out in index order, paced at param_stream_hz per link (the last one is index count-1, which MAVSDK takes as the
end). Every PARAM_SET is answered with PARAM_VALUE, rejected or not (how clients see the outcome), with a
STATUSTEXT giving the reason for a refusal.

The pipeline: a set is checked (`ParamStore.check`), validated by the configuration loader in the offload (one at
a time; `background.Offload`), then committed and applied on the control thread at the next tick. An accepted set's
PARAM_VALUE (the client's confirmation) goes out, to every link, only once the overlay that holds it is on disk
(written, fsync'd, renamed): a vehicle killed right after a confirmation must still have the value at the next
start. Gains of the running controllers apply live and bumplessly; mavlink.* live values through `apply_mavlink`;
the rest at the next start (said in a STATUSTEXT).
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from flightstack.mavlink.background import Offload
from flightstack.mavlink.common import SEV_INFO, SEV_WARNING, Access, EndpointCounters, Route
from flightstack.mavlink.links import Link, Links
from flightstack.mavlink.params import (
    PARAM_ID_BYTES,
    REAL32,
    ParamStore,
    PendingSet,
    Rejection,
    ValidatedSet,
    name_too_long,
    save_overlay,
    validate_data,
)
from flightstack.mavlink.vehicle_view import VehicleView

_SET_QUEUE_MAX = 16  # sets waiting for validation; beyond: refused "busy, try again"
_ECHOES_MAX = 256  # confirmations waiting for their save (only grows while saving fails)
_PARAMS_PER_TICK_MAX = 10.0  # a list is never sent faster than this many PARAM_VALUEs a tick and link
_SAVE_RETRY_S = 1.0


class ParamProtocol:
    """The parameter protocol of every link over one store (None: the vehicle has no parameters; requests are
    ignored, the routes stay, so the gate still refuses a stranger's PARAM_SET).

    offload: where validation and the overlay's writes run. param_stream_hz: PARAM_VALUEs per second while a list
    is sent (per link); tick_hz: the position loop's rate (Hz). apply_mavlink: takes the live mavlink.* values of an
    accepted configuration (the endpoint's heartbeat timeout, read budget, the ground-station source's timeouts)."""

    def __init__(self, links: Links, view: VehicleView, params: ParamStore | None, counters: EndpointCounters, *,
                 offload: Offload, param_stream_hz: float, tick_hz: float, apply_mavlink: Callable[[Any], None]):
        self._links = links
        self._view = view
        self.params = params
        self._counters = counters
        self._offload = offload
        self._credit_per_tick = float(param_stream_hz) / float(tick_hz)
        self._apply_mavlink = apply_mavlink
        self._set_queue: collections.deque[tuple[Link, str, float, int]] = collections.deque()
        self._validating: tuple[Link, PendingSet, Future] | None = None
        self._saving: tuple[int, Future] | None = None
        self._saved_revision = 0  # the newest revision on disk (open() takes the store's)
        self._save_retry_s = float("-inf")  # after a failed save, the next attempt not before this time (s)
        # PARAM_VALUE answers to sets, waiting for the overlay revision they report to be on disk:
        # (revision, index, value, note for the sender, sender's link, to every link (an accepted set))
        self._echoes: collections.deque[tuple[int, int, float, str, Link, bool]] = collections.deque()
        self.saves = 0  # overlay writes completed

    def routes(self) -> dict[str, Route]:
        ro = Access.READ_ONLY
        return {
            "PARAM_REQUEST_LIST": Route(self._on_request_list, ro),
            "PARAM_REQUEST_READ": Route(self._on_request_read, ro),
            "PARAM_SET": Route(self._on_set, Access.AUTHORITY, self._refuse_set),
        }

    def open(self) -> None:
        """The store's revision at open is on disk already."""
        if self.params is not None:
            self._saved_revision = self.params.revision

    def _value(self, mav: Any, index: int, value: float | None = None) -> Any:
        """PARAM_VALUE of parameter `index` with `value` (default: the current one)."""
        p = self.params
        assert p is not None
        v = p.value(index) if value is None else value
        return mav.param_value_encode(p.table[index].name.encode(), v, REAL32, p.count, index)

    # ------------------------------------------------------------------------------------------ reading

    def _on_request_list(self, link: Link, msg: Any, now: float) -> None:
        if self.params is not None and self.params.count:
            link.param_next = 0
            link.param_credit = 1.0

    def stream(self, link: Link) -> None:
        """The list in index order, paced at param_stream_hz (the last one is index count-1: MAVSDK's end)."""
        if link.param_next is None or self.params is None:
            return
        link.param_credit = min(link.param_credit + self._credit_per_tick, _PARAMS_PER_TICK_MAX)
        while link.param_credit >= 1.0 and link.param_next is not None:
            link.param_credit -= 1.0
            self._links.send(link, self._value(link.mav, link.param_next))
            link.param_next += 1
            if link.param_next >= self.params.count:
                link.param_next = None

    def _on_request_read(self, link: Link, msg: Any, now: float) -> None:
        p = self.params
        if p is None:
            return
        index = msg.param_index
        if index < 0:
            name = msg.param_id
            if len(name) >= PARAM_ID_BYTES:  # a 16-byte id is a truncated longer name: never answer another one
                self._links.statustext(SEV_WARNING, name_too_long(name), link)
                return
            found = p.index_of(name)
            if found is None:
                self._links.statustext(SEV_WARNING, f"unknown parameter {name}", link)
                return
            index = found
        if index >= p.count:
            self._links.statustext(SEV_WARNING, f"parameter index {index} out of range (0..{p.count - 1})", link)
            return
        self._links.send(link, self._value(link.mav, index))

    # ------------------------------------------------------------------------------------------ setting

    def _refuse_set(self, link: Link, msg: Any) -> None:
        """PARAM_SET refused by the gate: echo the unchanged value (how clients see a failed set)."""
        p = self.params
        index = p.index_of(msg.param_id) if p is not None else None
        if index is not None:
            self._links.send(link, self._value(link.mav, index))

    def _on_set(self, link: Link, msg: Any, now: float) -> None:
        p = self.params
        if p is None:
            return
        self._counters.param_sets += 1
        name = msg.param_id
        if len(self._set_queue) >= _SET_QUEUE_MAX:
            idx = p.index_of(name)
            self._reject(link, Rejection(name, -1 if idx is None else idx, f"{name}: busy, try again"))
            return
        self._set_queue.append((link, name, float(msg.param_value), int(msg.param_type)))
        self.poll(now)

    def _reject(self, link: Link, rejection: Rejection) -> None:
        """Refused: say why now, and echo the unchanged value (how clients detect a failed set) to the sender. If an
        earlier set of the vehicle is still being saved, the echo waits for that save like a confirmation would:
        the value it carries may be that earlier, not yet saved, one."""
        self._counters.param_rejected += 1
        self._links.statustext(SEV_WARNING, rejection.reason, link)
        p = self.params
        if rejection.index >= 0 and p is not None:
            self._echoes.append((p.revision, rejection.index, p.value(rejection.index), "", link, False))
            self.send_echoes()

    def poll(self, now: float) -> None:
        """Advance the pipeline: one validation in flight at a time, applied here (control thread); one save."""
        p = self.params
        if p is None:
            return
        if self._validating is not None and self._validating[2].done():
            link, pending, fut = self._validating
            self._validating = None
            try:
                result = p.conclude(pending, fut.result())
            except Exception as exc:  # noqa: BLE001  the worker died or the loader raised: refuse, say why
                result = Rejection(pending.spec.name, pending.index,
                                   f"{pending.spec.name}: validation failed ({type(exc).__name__})")
                self._offload.failed(exc)
            self._finish(link, result)
        while self._set_queue and self._validating is None:
            link, name, value, ptype = self._set_queue.popleft()
            checked = p.check(name, value, ptype, self._view.armed)
            if isinstance(checked, Rejection):
                self._reject(link, checked)
                continue
            if self._offload.inline:
                self._finish(link, p.validate(checked))
            else:
                fut = self._offload.submit(validate_data, checked.data, tuple(p.cfg.sources))
                self._validating = (link, checked, fut)
        self._poll_save(now)
        if self._saved_revision < p.revision and now >= self._save_retry_s:
            self._save()

    def _poll_save(self, now: float) -> None:
        if self._saving is None or not self._saving[1].done():
            return
        revision, fut = self._saving
        self._saving = None
        exc = fut.exception()
        if exc is not None:
            self._links.statustext(SEV_WARNING, f"parameter save failed ({type(exc).__name__}: {exc}): the value "
                                   "is in use but not saved nor confirmed; retrying")
            self._offload.failed(exc)
            self._save_retry_s = now + _SAVE_RETRY_S
        else:
            self._saved_revision = revision
            self.saves += 1
            self.send_echoes()

    def _finish(self, link: Link, result: ValidatedSet | Rejection) -> None:
        """An accepted set is committed and applied now; its PARAM_VALUE goes out once it is on disk."""
        p = self.params
        assert p is not None
        if isinstance(result, Rejection):
            self._reject(link, result)
            return
        p.commit(result)
        note = self._apply(result)
        index = result.pending.index
        self._echoes.append((p.revision, index, p.value(index), note, link, True))
        if len(self._echoes) > _ECHOES_MAX:  # saving keeps failing and a client keeps setting: forget the oldest
            self._echoes.popleft()
        if p.overlay_path is None:  # nothing to persist: confirmed at once
            self._saved_revision = p.revision
            self.send_echoes()
            return
        self._save()

    def send_echoes(self) -> None:
        """PARAM_VALUE (to every link, so other ground stations see the change) for each set now on disk."""
        q = self._echoes
        links = self._links
        if self.params is None or not links.links:
            return
        while q and q[0][0] <= self._saved_revision:
            _, index, value, note, link, to_all = q.popleft()
            if to_all:
                links.send_all(self._value(links.mav, index, value))
            elif link in links.links:
                links.send(link, self._value(link.mav, index, value))
            if note and link in links.links:
                links.statustext(SEV_INFO, note, link)

    def _save(self) -> None:
        """Persist the newest revision (debounced: one write in flight; the next one takes all that came since)."""
        p = self.params
        if p is None or p.overlay_path is None or self._saving is not None:
            return
        revision, overrides = p.snapshot()
        if self._offload.inline:
            try:
                p.save(overrides)
            except OSError as exc:
                self._links.statustext(SEV_WARNING, f"parameter save failed ({exc}): the value is in use but not "
                                       "saved nor confirmed; retrying")
                self._save_retry_s = self._view.now_s() + _SAVE_RETRY_S
                return
            self._saved_revision = revision
            self.saves += 1
            self.send_echoes()
            return
        self._saving = (revision, self._offload.submit(save_overlay, p.overlay_path, overrides))

    def _apply(self, result: ValidatedSet) -> str:
        """Make a committed value take effect where it can now; returns a note for the GCS ('' if live)."""
        spec = result.pending.spec
        cfg = result.cfg
        path = spec.path
        if path[0] == "control" and spec.apply == "live":
            loop = path[1]
            section = getattr(cfg.control, loop)
            kind, axis = path[2], path[3]  # control.<loop>.<kind>.<axis>.<gain>
            gains = getattr(getattr(section, kind), axis)
            running = self._view.controller_kind(loop)
            if kind != running:
                return f"{spec.name} saved ({loop} runs {running}, not {kind})"
            self._view.set_gains(loop, axis, gains)  # bumpless: the integral output stays continuous
            return ""
        if path[0] == "mavlink" and spec.apply == "live":
            self._apply_mavlink(cfg)
            return ""
        return f"{spec.name} saved: applies after restart"

    # -------------------------------------------------------------------------------------------- exit

    def close(self, event: Callable[[str], None]) -> None:
        """At exit, after the offload's shutdown: a save it completed counts; the newest revision is written here
        (the control loop is over: writing blocks nobody); the confirmations of what is on disk go out."""
        fut = self._saving[1] if self._saving is not None else None
        if fut is not None and fut.done() and not fut.cancelled() and fut.exception() is None:
            self._saved_revision = self._saving[0]  # type: ignore[index]
        self._saving = None
        p = self.params
        if p is not None and p.overlay_path is not None and self._saved_revision < p.revision:
            try:
                p.save(p.snapshot()[1])
            except OSError as exc:
                event(f"parameter save failed at exit: {exc}")
            else:
                self._saved_revision = p.revision
                self.saves += 1
        self.send_echoes()  # what is on disk now is confirmed; the rest never was
