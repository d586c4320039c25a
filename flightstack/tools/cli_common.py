"""What the `flightstack` subcommand modules share: the configuration options, loading the `Config` a subcommand
is handed, dispatching to it, and the one-line report of a vehicle that could not start.

A subcommand that flies or inspects the vehicle declares the configuration options with `add_config_options`; the
command line then loads the configuration once, with `flightstack.config.load_layered` (the --config files, the
--optional-config files that exist, the saved parameter overlay), and calls the subcommand as ``func(args, cfg)``.
Subcommands never load the configuration themselves, so every command layers the same way.
"""

from __future__ import annotations

import argparse
import sys

from flightstack.config import Config, default_config_path, load_layered

#: Exit code of a configuration or usage error (the problem list is printed).
EXIT_CONFIG = 2


def add_config_options(p: argparse.ArgumentParser) -> None:
    """--config (repeatable) and --optional-config (repeatable); the subcommand is called with the Config."""
    p.add_argument("--config", action="append", metavar="FILE",
                   help="YAML file; repeat to overlay (later files override keys). Default: config/quad.yaml")
    p.add_argument("--optional-config", action="append", metavar="FILE",
                   help="an overlay applied after the --config files only if it exists (tuned parameters)")
    add_params_options(p)
    p.set_defaults(with_config=True)


def add_params_options(p: argparse.ArgumentParser) -> None:
    """--params FILE / --no-params: which parameter overlay (tuned parameters a ground station saved) to load and,
    for `sitl` and `run`, to persist PARAM_SETs to."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--params", metavar="FILE", default=None,
                   help="the parameter overlay to load and save PARAM_SETs to (default: mavlink.params_overlay; "
                        "from a source checkout $XDG_STATE_HOME/flightstack/sitl-params.yaml)")
    g.add_argument("--no-params", action="store_true", help="ignore the parameter overlay (and save no PARAM_SET)")


def params_choice(args: argparse.Namespace) -> bool | str:
    """The parameter overlay the options chose: True the default one, a path (--params), False none."""
    if getattr(args, "no_params", False):
        return False
    return getattr(args, "params", None) or True


def config_from_args(args: argparse.Namespace) -> Config:
    """The configuration a subcommand flies with: `load_layered` of the --config files (default
    config/quad.yaml), the --optional-config files that exist and the parameter overlay (`params_choice`) if it
    exists. Says on stderr which tuned files it loaded and what each changed. Raises ConfigError."""
    paths = list(args.config) if getattr(args, "config", None) else [str(default_config_path())]
    notes: list[str] = []
    cfg = load_layered(paths, optional=getattr(args, "optional_config", None) or (), params_overlay=params_choice(args),
                       notes=notes)
    for line in notes:
        print(line, file=sys.stderr)
    return cfg


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed subcommand: ``func(args, cfg)`` with the loaded configuration if it declared the
    configuration options, else ``func(args)``. Errors propagate (`main` reports them)."""
    if getattr(args, "with_config", False):
        return int(args.func(args, config_from_args(args)) or 0)
    return int(args.func(args) or 0)


def startup_failure(exc: BaseException, hint: str = "") -> int:
    """One line for a vehicle that could not start (a socket the configuration names, a device that does not
    answer, a vehicle that is not still); the exit code: the exception's `exit_code` (BindError: 2 if the
    configuration cannot work on this host, 1 if the port is in use), else 1 (the environment)."""
    text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
    print(f"error: {' '.join((text + hint).split())}", file=sys.stderr)
    return int(getattr(exc, "exit_code", 1))
