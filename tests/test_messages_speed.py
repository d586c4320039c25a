"""The setpoint messages keep their dataclass API with the faster written __init__ (flightstack/messages.py):
the same signature and defaults as the fields declare, every field stored, frozen, comparable, replaceable."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from flightstack.messages import AttitudeSetpoint, PositionSetpoint


@pytest.mark.parametrize("cls", [AttitudeSetpoint, PositionSetpoint])
def test_the_written_init_has_the_fields_signature_and_defaults(cls: type) -> None:
    """GIVEN the dataclass fields THEN __init__ takes exactly them, in order, with the declared defaults (a field
    added or a default changed without the __init__ fails here)."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    fields = dataclasses.fields(cls)
    assert [p.name for p in params] == [f.name for f in fields]
    for p, f in zip(params, fields):
        want = inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default
        assert p.default == want, f.name


@pytest.mark.parametrize("cls", [AttitudeSetpoint, PositionSetpoint])
def test_every_field_is_stored_where_it_belongs_and_the_message_is_frozen(cls: type) -> None:
    """GIVEN a message built with a distinct value per field (positionally and by keyword) THEN each field reads
    its own value back, the two are equal, assigning raises FrozenInstanceError, and dataclasses.replace works."""
    names = [f.name for f in dataclasses.fields(cls)]
    values = [float(i) + 0.5 if cls is AttitudeSetpoint else (float(i), 1.0, 2.0) for i in range(len(names))]
    if cls is PositionSetpoint:
        values[names.index("yaw_rad")] = 0.25
    a, b = cls(*values), cls(**dict(zip(names, values)))
    assert [getattr(a, n) for n in names] == values
    assert a == b and hash(a) == hash(b)
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(a, names[0], values[1])
    c = dataclasses.replace(a, yaw_rad=-1.0)
    assert c.yaw_rad == -1.0 and getattr(c, names[0]) == values[0]
    assert repr(a).startswith(cls.__name__ + "(")
