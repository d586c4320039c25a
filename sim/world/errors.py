"""The world's exceptions, in a module that stays plain Python: the compiled world (mypyc) cannot define a class
that inherits from a builtin exception type, so the compiled modules import their exceptions from here."""

from __future__ import annotations


class LockstepError(RuntimeError):
    """The lockstep clock waited too long for the stack to read what the world sent."""
