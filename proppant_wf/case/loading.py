"""The one reader of every YAML and CSV file ``pwf`` takes as input: cases, studies, sweeps, measurements.

Files are data that people share and edit in any editor, so each is read defensively and refused in one line
that names the file (and, where it can, the line):

* bytes are decoded as UTF-8 (a UTF-8 byte-order mark is accepted); a file in another encoding -- a latin-1
  byte, a UTF-16 file from a Windows editor, a binary file -- is refused with the advice to save it as UTF-8;
  a file over :data:`MAX_YAML_BYTES` / :data:`MAX_CSV_BYTES` is refused before it is read;
* YAML goes through :class:`_Loader`, a ``yaml.SafeLoader`` that bounds the nesting (:data:`MAX_DEPTH`, checked
  while composing, before PyYAML's recursive composer could overflow the stack) and the values that aliases
  expand to (:data:`MAX_VALUES`, counted on the node graph, in which an alias is one shared node: an alias bomb
  is refused while it is still a few hundred bytes, before any copy, ``repr`` or hash would expand it);
  refuses recursive aliases, duplicate keys, keys that are lists or mappings, integers beyond 64 bits and
  every tag but plain values, lists and mappings; reads every key as the string written (``1: a`` and
  ``~: b`` are the keys ``"1"`` and ``"~"``, so keys always sort and compare as strings) and dates as strings;
* :func:`show` echoes a value in a message in at most :data:`ECHO_CHARS` characters (``repr``, shortened), so a
  refusal stays one short line whatever the file holds.

The section helpers (:func:`mapping`, :func:`unknown_key`, :func:`key_text`) are shared by the case, study and
sweep readers.
"""

from __future__ import annotations

import codecs
import difflib
import reprlib
import unicodedata
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from proppant_wf.errors import CaseError

#: Deepest nesting of lists and mappings a file may have, aliases expanded (a case file needs four).
MAX_DEPTH = 32
#: Most values (scalars, lists, mappings) a YAML file may hold once its aliases are expanded.
MAX_VALUES = 100_000
#: Largest YAML file (bytes): case, study and sweep files are a few kilobytes.
MAX_YAML_BYTES = 1 << 20
#: Largest CSV file (bytes): a measurement file holds tens of rows.
MAX_CSV_BYTES = 16 << 20
#: Most characters of a value echoed in a message.
ECHO_CHARS = 60
#: Most characters of a key named in a message (the longest field name of a pwf file has 24).
KEY_CHARS = 40
#: Integers a file may hold: int64 (larger ones overflow every float conversion downstream).
_INT_LIMIT = 2**63

_BOMS = ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"), (codecs.BOM_UTF16_LE, "UTF-16"),
         (codecs.BOM_UTF16_BE, "UTF-16"))

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict, _REPR.maxset = 3, 6, 6, 6, 6
_REPR.maxstring, _REPR.maxother, _REPR.maxlong = ECHO_CHARS, ECHO_CHARS, 40


# --- echoing values ----------------------------------------------------------------------------------------

def show(value: Any, limit: int = ECHO_CHARS) -> str:
    """``repr(value)`` in at most ``limit`` characters (``...`` marks a cut): how a message echoes a value.

    Short values read exactly as ``repr`` (``'8G'``, ``[1, 2]``); long strings, long lists and deep nesting are
    shortened by :mod:`reprlib` without walking all of them, so a huge value costs no time to echo.
    """
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**40:
        return f"<an integer of about {int(value.bit_length() * 0.30103) + 1} digits>"  # repr may refuse it
    try:
        # a string (a path) is shown up to ``limit``; reprlib shortens what nests (lists, mappings)
        text = repr(value[:limit]) if isinstance(value, str) else _REPR.repr(value)
    except (ValueError, RecursionError, TypeError):  # an int repr() refuses, a broken __repr__
        text = f"<{type(value).__name__}>"
    text = text.encode("utf-8", "backslashreplace").decode("utf-8")  # lone surrogates cannot be printed
    return text if len(text) <= limit else text[:limit - 3] + "..."


def key_text(key: Any) -> str:
    """A key as a message names it: a plain name as written, anything else (newlines, long keys) as :func:`show`."""
    if isinstance(key, str) and 0 < len(key) <= KEY_CHARS and key.isprintable() and key.strip() == key:
        return key
    return show(key, KEY_CHARS)


def one_line(text: str, limit: int | None = None) -> str:
    """``text`` with control characters escaped (so it is one printable line), cut to ``limit`` characters."""
    out = "".join(c if c.isprintable() or c == " " else _escape(c) for c in text)
    out = out.encode("utf-8", "backslashreplace").decode("utf-8")
    return out if limit is None or len(out) <= limit else out[:limit - 3] + "..."


def _escape(char: str) -> str:
    return repr(char)[1:-1] if unicodedata.category(char) != "Zs" else " "


# --- sections ----------------------------------------------------------------------------------------------

def path_text(path: str | Path, limit: int = 150) -> str:
    """A path as a message names it: as written while it is short and printable, else shortened (:func:`show`)."""
    text = str(path)
    return text if len(text) <= limit and text.isprintable() else show(text, limit)


def mapping(value: Any, field: str, error: type[CaseError] = CaseError) -> dict[str, Any]:
    """``value`` if it is a mapping (``{}`` for none), else ``error``: ``<field>: must be a mapping of fields``."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise error(f"{field}: must be a mapping of fields, got {show(value)}")
    return value


def unknown_key(section: dict[Any, Any], allowed: set[str] | frozenset[str]) -> str | None:
    """The first key (as text, in string order) of ``section`` that is not in ``allowed``; ``None`` if none.

    Keys are compared as strings: a section built in Python may hold ``1`` beside ``"foo"``, which ``sorted``
    alone cannot order.
    """
    unknown = [k for k in section if not isinstance(k, str) or k not in allowed]
    return key_text(min(unknown, key=str)) if unknown else None


def allowed_text(names: Any, given: str | None = None, limit: int = 120) -> str:
    """The allowed names of a refusal, sorted: all of them while they fit in ``limit`` characters; else the
    ones closest to ``given`` and as many others as fit, with the count (so the line stays short)."""
    names = sorted(names)
    text = ", ".join(names)
    if len(text) <= limit:
        return text
    close = difflib.get_close_matches(given, names, n=3, cutoff=0.6) if given else []
    shown = close + [n for n in names if n not in close]
    while len(", ".join(shown)) > limit - 20 and len(shown) > 1:
        shown.pop()
    return f"{', '.join(shown)}, ... ({len(names)} in all)"


# --- files -------------------------------------------------------------------------------------------------

def read_text(path: str | Path, label: str, error: type[CaseError] = CaseError,
              max_bytes: int = MAX_YAML_BYTES) -> str:
    """The text of the file ``path``, decoded as UTF-8; ``error`` (one line starting ``label``) if it cannot be.

    Refused: a file that cannot be read or is a folder, one over ``max_bytes``, one with a UTF-16/32 byte-order
    mark or NUL bytes, and one that is not UTF-8 (the message gives the first bad byte and its line).
    """
    path = Path(path)
    try:
        folder = path.is_dir()
        raw = b"" if folder else _read_bytes(path, max_bytes + 1)
    except OSError as exc:  # missing, unreadable, a name too long
        raise error(f"{label}: cannot be read ({exc.strerror or type(exc).__name__})") from None
    except ValueError:  # a NUL byte in the path
        raise error(f"{label}: cannot be read (not a valid path)") from None
    if folder:
        raise error(f"{label}: is a folder, not a file")
    if len(raw) > max_bytes:
        raise error(f"{label}: larger than {max_bytes:,} bytes; a pwf input file is far smaller")
    for bom, name in _BOMS:
        if raw.startswith(bom):
            raise error(f"{label}: {name} text; save the file as UTF-8")
    try:
        text = raw.decode("utf-8-sig")  # an editor's UTF-8 byte-order mark is dropped
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise error(f"{label}: not UTF-8 text (byte 0x{raw[exc.start]:02x} on line {line}); "
                    "save the file as UTF-8") from None
    if "\x00" in text:
        line = text[:text.index("\x00")].count("\n") + 1
        raise error(f"{label}: NUL bytes on line {line} (UTF-16 text or a binary file?); save the file as UTF-8")
    return text


def _read_bytes(path: Path, limit: int) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(limit)


def load_yaml(path: str | Path, label: str, error: type[CaseError] = CaseError) -> Any:
    """The YAML file ``path`` read (:func:`read_text`) and parsed (:func:`parse_yaml`)."""
    return parse_yaml(read_text(path, label, error), label, error)


def parse_yaml(text: str, label: str, error: type[CaseError] = CaseError) -> Any:
    """The one YAML document of ``text``, read by :class:`_Loader`; ``error`` (one line naming the line) if not."""
    loader = None
    try:
        loader = _Loader(text)  # its reader checks the characters at once
        node = loader.get_single_node()
        return None if node is None else loader.construct_document(node)
    except _Refused as exc:
        raise error(f"{label}: line {exc.line}: {exc.message}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}" if mark is not None else ""
        why = one_line(exc.problem or exc.context or "syntax error", 100)
        raise error(f"{label}: not valid YAML{where} ({why})") from None
    except yaml.reader.ReaderError as exc:  # a control character
        line = text[:exc.position].count("\n") + 1
        raise error(f"{label}: not valid YAML at line {line} (character U+{exc.character:04X} is not allowed)") \
            from None
    except (yaml.YAMLError, RecursionError) as exc:
        raise error(f"{label}: not valid YAML ({one_line(str(exc), 100)})") from None
    except (ValueError, KeyError, TypeError, OverflowError) as exc:  # a constructor's own failure
        raise error(f"{label}: a value cannot be read ({type(exc).__name__})") from None
    finally:
        if loader is not None:
            loader.dispose()


class _Refused(Exception):
    """A limit of :class:`_Loader` (depth, size, aliases, tags, keys), with the line it was found on."""

    def __init__(self, message: str, node_or_mark: Any) -> None:
        mark = getattr(node_or_mark, "start_mark", node_or_mark)
        self.message, self.line = message, (mark.line + 1 if mark is not None else 0)
        super().__init__(message)


class _Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` with bounded depth and alias expansion, string keys and plain values only."""

    # plain values, lists and mappings only: !!binary, !!set, !!omap, !!pairs and local tags are refused
    # (construct_undefined), and a date stays the string it was written as (no field of a pwf file is a date)
    yaml_constructors = {tag: yaml.SafeLoader.yaml_constructors[tag] for tag in (
        "tag:yaml.org,2002:null", "tag:yaml.org,2002:bool", "tag:yaml.org,2002:float",
        "tag:yaml.org,2002:str", "tag:yaml.org,2002:seq", "tag:yaml.org,2002:map")}
    yaml_constructors["tag:yaml.org,2002:timestamp"] = yaml.SafeLoader.construct_yaml_str

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._extent: dict[int, tuple[int, int]] = {}  # id(node) -> (values once expanded, expanded height)

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        """Compose one node, refusing a file nested deeper than :data:`MAX_DEPTH` before recursing further."""
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            target = self.anchors.get(event.anchor)
            if target is not None and id(target) not in self._extent:  # an alias inside its own anchor
                raise _Refused(f"alias *{key_text(event.anchor)} refers to a value that contains it", event)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Refused(f"nested deeper than {MAX_DEPTH} levels; a pwf file needs a few", self.peek_event())
            node = super().compose_node(parent, index)
        finally:
            self._depth -= 1
        if id(node) not in self._extent:
            self._measure(node)
        return node

    def _measure(self, node: Node) -> None:
        """Record the node's size and height as its aliases expand them; refuse beyond the limits.

        Children are composed (and measured) before their parent, so each node costs its own children only: the
        counts grow exponentially for an alias bomb while the node graph and this work stay small.
        """
        children: list[Node] = []
        if isinstance(node, SequenceNode):
            children = node.value
        elif isinstance(node, MappingNode):
            children = [n for pair in node.value for n in pair]
        size, height = 1, 1
        for child in children:
            child_size, child_height = self._extent[id(child)]
            size, height = size + child_size, max(height, child_height + 1)
        if size > MAX_VALUES:
            raise _Refused(f"holds more than {MAX_VALUES:,} values once its aliases are expanded "
                           "(an alias bomb?); write the values out", node)
        if height > MAX_DEPTH:
            raise _Refused(f"nested deeper than {MAX_DEPTH} levels once its aliases are expanded", node)
        self._extent[id(node)] = (size, height)

    def construct_mapping(self, node: Node, deep: bool = False) -> dict[str, Any]:
        """A mapping whose keys are the scalars as written; duplicate keys and collection keys are refused."""
        if not isinstance(node, MappingNode):
            raise _Refused(f"expected a mapping, found a {node.id}", node)
        seen: set[str] = set()
        for key_node, _ in node.value:
            if not isinstance(key_node, ScalarNode):
                raise _Refused("a key is a list or mapping; keys must be names", key_node)
            if key_node.tag != "tag:yaml.org,2002:merge":
                if key_node.value in seen:
                    raise _Refused(f"key {show(key_node.value, 60)} is given twice", key_node)
                seen.add(key_node.value)
        self.flatten_mapping(node)  # `<<: *base` merges (counted in the node's size already)
        return {key_node.value: self.construct_object(value_node, deep=deep) for key_node, value_node in node.value}

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        """A value; one that its tag cannot make (``!!float abc``, ``!!bool maybe``) is refused, not raised."""
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, KeyError, TypeError, OverflowError):
            raise _Refused(f"{show(getattr(node, 'value', ''), 40)} cannot be read as {node.tag.rsplit(':', 1)[-1]}",
                           node) from None

    def construct_undefined(self, node: Node) -> Any:
        raise _Refused(f"tag {show(node.tag)} is not allowed; pwf files hold plain values, lists and mappings",
                       node)

    def construct_yaml_int(self, node: Node) -> int:
        """An integer of at most 64 bits (larger ones overflow later float conversions, or ``repr``)."""
        if len(node.value) > 64:
            raise _Refused(f"integer {show(node.value, 40)} is beyond 64 bits", node)
        value = super().construct_yaml_int(node)
        if abs(value) >= _INT_LIMIT:
            raise _Refused(f"integer {show(node.value, 40)} is beyond 64 bits", node)
        return value


_Loader.add_constructor("tag:yaml.org,2002:int", _Loader.construct_yaml_int)
_Loader.add_constructor(None, _Loader.construct_undefined)
