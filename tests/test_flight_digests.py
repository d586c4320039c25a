"""Refactors keep the flights: the reference lockstep flights are bit-identical to the stored digests
(tests/flight_digests.py says how to update them, and when that is allowed)."""

from __future__ import annotations

import json

import pytest

from flight_digests import FLIGHTS, SEEDS, STORE, fly


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("name", sorted(FLIGHTS))
def test_reference_flight_is_bit_identical_to_its_stored_digests(name, seed, tmp_path):
    stored = json.loads(STORE.read_text())[f"{name}/seed{seed}"]
    now = fly(name, seed, tmp_path)
    changed = sorted(k for k in stored.keys() | now.keys() if stored.get(k) != now.get(k))
    assert not changed, f"{name}/seed{seed}: columns that changed: {changed[:12]}"
