"""Reading YAML for the configuration: regular files only, bounded size, UTF-8, bounded composition.

Whatever a file holds, reading it ends in data or in a one-line `ConfigError` naming the file (and the line), in
well under a second:

- Only regular files are read (a FIFO, device, socket or directory is refused from its `stat` before it is opened:
  opening a FIFO for reading blocks until a writer comes), at most ``MAX_FILE_BYTES``, as UTF-8 (UTF-16/32, NUL
  bytes and undecodable bytes are refused with the line and offset).
- The YAML is bounded while PyYAML composes it, with its loader hooks: nesting at most ``MAX_DEPTH`` levels, at
  most ``MAX_NODES`` nodes counting every use of an alias at its full size (an alias bomb stops at the first alias
  that crosses the cap; a recursive alias is refused), integer literals at most ``MAX_INT_CHARS`` characters, no
  duplicate key in a mapping (both line numbers are given). Anchors, aliases and merge keys in moderation are fine.
- Exponent floats without a dot (``6e-6``, ``1e999``) are numbers as in YAML 1.2, not strings as in PyYAML's
  YAML 1.1, so ``1e999`` reads as an infinity (which the loader then refuses).
"""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml

from flightstack.config.errors import ConfigError, key_text, short

#: Bounds of what the loader reads. quad.yaml is 12 kB, ~600 nodes, 5 levels deep.
MAX_FILE_BYTES = 128 * 1024  # ten times the largest shipped file; pure-Python PyYAML reads ~200 kB/s
MAX_DEPTH = 32
MAX_NODES = 20_000
MAX_INT_CHARS = 20  # a 64-bit integer has 20 characters with its sign
MAX_STR_CHARS = 4096  # a one-line string (the schema's check; here for the limits' one place)
MAX_LIST_ITEMS = 256  # any list in the schema (links, allowlist, gusts, ...)


class _YamlRefused(yaml.MarkedYAMLError):
    """A bound of the loader was crossed (depth, nodes, integer length, duplicate key, recursive alias)."""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's SafeLoader with the bounds of the module docstring, enforced while the document is composed, so a
    hostile file is refused before any expensive work: the composer counts every node, an alias at the full size
    of the node it names (PyYAML shares alias nodes, but everything downstream walks the expanded tree)."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0
        self._sizes: dict[int, int] = {}  # id(node) -> expanded size, set once the node is complete

    def _count(self, n: int, mark: Any) -> None:
        self._nodes += n
        if self._nodes > MAX_NODES:
            raise _YamlRefused(None, None, f"more than {MAX_NODES} nodes, counting every alias at the size of what "
                                           f"it names (an alias bomb?)", mark)

    def compose_node(self, parent: Any, index: Any) -> Any:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            target = self.anchors.get(event.anchor)
            if target is not None:
                size = self._sizes.get(id(target))
                if size is None:  # the anchored node is still being composed: the alias is inside it
                    raise _YamlRefused(None, None, f"alias *{event.anchor} is inside the node it names (a recursive "
                                                   f"structure)", event.start_mark)
                self._count(size, event.start_mark)
            return super().compose_node(parent, index)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _YamlRefused(None, None, f"nested deeper than {MAX_DEPTH} levels", event.start_mark)
            self._count(1, event.start_mark)
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        sizes = self._sizes
        if isinstance(node, yaml.SequenceNode):
            size = 1 + sum(sizes.get(id(child), 1) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            size = 1 + sum(sizes.get(id(k), 1) + sizes.get(id(v), 1) for k, v in node.value)
        else:
            size = 1
        sizes[id(node)] = size
        return node

    def construct_yaml_int(self, node: Any) -> int:
        if len(node.value) > MAX_INT_CHARS:
            raise _YamlRefused(None, None, f"an integer of {len(node.value)} characters (at most {MAX_INT_CHARS})",
                               node.start_mark)
        return super().construct_yaml_int(node)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if not isinstance(key_node, yaml.ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # merge keys (<<) may legitimately be overridden by the keys beside them
                key = self.construct_object(key_node, deep=True)
                try:
                    line = seen.get(key)
                except TypeError:
                    continue  # unhashable: PyYAML refuses it itself
                here = key_node.start_mark.line + 1
                if line is not None:
                    raise _YamlRefused(None, None, f"duplicate key {key_text(key)} (lines {line} and {here})",
                                       key_node.start_mark)
                seen[key] = here
        return super().construct_mapping(node, deep)

    def construct_object(self, node: Any, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, KeyError, AttributeError, OverflowError, IndexError) as exc:
            # explicit tags reach PyYAML's constructors with values they do not check (!!int abc, 2001-13-45)
            raise _YamlRefused(None, None, f"cannot read {short(str(node.value))} as {node.tag} ({exc})",
                               node.start_mark) from None


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_yaml_int)
# YAML 1.2 floats with an exponent and no dot or no exponent sign (1e-6, 1e300, 2E5): PyYAML's YAML 1.1 rules read
# them as strings, which would refuse `thrust_coeff: 6e-6` as "not a number" and hide 1e999 (an infinity).
_BoundedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))

_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
               (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    for test, name in _FILE_KINDS:
        if test(mode):
            return name
    return "not a regular file"


def read_regular_file(path: str | Path, max_bytes: int = MAX_FILE_BYTES, kind: str = "YAML file") -> bytes:
    """The bytes of a regular file of at most `max_bytes`; OSError/ValueError become a one-line ConfigError.
    `kind` names what the file should be in the messages ("YAML file", "QGroundControl .plan file").

    A FIFO, device, socket or directory is refused from its `stat` before it is opened (opening a FIFO for reading
    blocks until a writer comes), and the descriptor is opened non-blocking and checked again (the path may have
    been replaced in between)."""
    p = str(path)
    try:
        st = os.stat(p)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError([f"{p}: not a regular file (it is {_kind(st.st_mode)}): give a {kind}"])
        if st.st_size > max_bytes:
            raise ConfigError([f"{p}: file of {st.st_size} bytes, more than the {max_bytes} a {kind} may have"])
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0))
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise ConfigError([f"{p}: not a regular file (it is {_kind(st.st_mode)}): give a {kind}"])
            chunks, total = [], 0
            while total <= max_bytes:
                chunk = os.read(fd, max_bytes + 1 - total)
                if not chunk:
                    break
                chunks.append(chunk)
                total += len(chunk)
        finally:
            os.close(fd)
    except OSError as exc:
        raise ConfigError([f"{p}: cannot read the file ({exc.strerror or exc})"]) from None
    except ValueError as exc:  # e.g. an embedded NUL character in the name
        raise ConfigError([f"{p!r}: not a usable file name ({exc})"]) from None
    data = b"".join(chunks)
    if len(data) > max_bytes:
        raise ConfigError([f"{p}: more than the {max_bytes} bytes a {kind} may have"])
    return data


def decode_utf8(p: str, data: bytes) -> str:
    """UTF-8 text (a UTF-8 byte-order mark is dropped); anything else is refused with where it fails."""
    for bom, name in ((b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe\x00\x00", "UTF-32"), (b"\xfe\xff", "UTF-16"),
                      (b"\xff\xfe", "UTF-16")):
        if data.startswith(bom):
            raise ConfigError([f"{p}: {name} text (byte-order mark {bom.hex(' ')}): save the file as UTF-8"])
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    nul = data.find(b"\x00")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise ConfigError([f"{p}: line {line}: NUL byte at offset {nul} (UTF-16 without a byte-order mark, or a "
                           f"binary file?): save the file as UTF-8 text"])
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise ConfigError([f"{p}: line {line}: byte 0x{data[exc.start]:02X} at offset {exc.start} is not UTF-8 "
                           f"({exc.reason}): save the file as UTF-8 text"]) from None


def parse_yaml(text: str, name: str) -> Any:
    """Parse YAML text with the loader's bounds; any failure is a one-line ConfigError naming `name` and the line."""
    loader = None
    try:
        loader = _BoundedLoader(text)  # the reader checks the characters here already
        return loader.get_single_data()
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, max(0, exc.position)) + 1
        char = exc.character if isinstance(exc.character, str) else chr(exc.character)
        raise ConfigError([f"{name}: line {line}: not valid YAML (character U+{ord(char):04X} is not allowed in "
                           f"YAML text)"]) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" line {mark.line + 1}, column {mark.column + 1}:" if mark is not None else ""
        problem = exc.problem or exc.context or "syntax error"
        if isinstance(exc, _YamlRefused):
            raise ConfigError([f"{name}:{where} refused: {problem}"]) from None
        context = f", {exc.context}" if exc.context and exc.problem else ""
        raise ConfigError([f"{name}:{where} not valid YAML ({problem}{context})"]) from None
    except yaml.YAMLError as exc:
        raise ConfigError([f"{name}: not valid YAML ({exc})"]) from None
    except (ValueError, TypeError, KeyError, AttributeError, OverflowError, IndexError, RecursionError) as exc:
        raise ConfigError([f"{name}: not valid YAML ({type(exc).__name__}: {exc})"]) from None
    finally:
        if loader is not None:
            loader.dispose()


def read_yaml(path: str | Path) -> Any:
    """Read one YAML file (regular, bounded, UTF-8); every failure is a ConfigError naming the file and the line.
    An empty file (or one with comments only) reads as {}."""
    p = str(path)
    data = parse_yaml(decode_utf8(p, read_regular_file(p)), p)
    return {} if data is None else data

