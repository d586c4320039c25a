"""Test-session settings: the user state directory (tuned parameters a source checkout persists, see
flightstack.config.layers.state_dir) is a temporary folder for the whole session, so no test reads or writes the
real ~/.local/state/flightstack and subprocesses inherit the same folder."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(autouse=True, scope="session")
def _state_dir(tmp_path_factory: pytest.TempPathFactory) -> None:
    os.environ["XDG_STATE_HOME"] = str(tmp_path_factory.mktemp("xdg-state"))
