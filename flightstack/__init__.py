"""flightstack: a finite-time sliding-mode flight stack for a multirotor on a Raspberry Pi."""

#: the package version (pyproject.toml's; `flightstack --version` prints it)
__version__ = "0.1.0"
