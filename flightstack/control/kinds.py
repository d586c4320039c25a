"""The controller kinds a loop can run, declared once.

`ftsmc` is the paper's finite-time sliding-mode controller ((4)-(6), (16)-(18)), `pid` the cascaded P-PID of
Fig. 3 / (24), `asmc` adaptive sliding mode (k' = gamma |s|). The order is the MAVLink enumeration of
`ATT_CTRL` / `POS_CTRL` (0 = ftsmc, 1 = pid, 2 = asmc): never reorder, append.
"""

from __future__ import annotations

from typing import Literal, get_args

#: A controller kind, as the YAML key `control.<loop>.controller` spells it.
ControllerKind = Literal["ftsmc", "pid", "asmc"]

#: Every kind, in the MAVLink enumeration order.
CONTROLLER_KINDS: tuple[str, ...] = get_args(ControllerKind)
