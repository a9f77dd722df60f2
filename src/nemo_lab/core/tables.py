"""The one bounded reader of structured text: CSV rows and YAML documents.

Both read a regular UTF-8 file of bounded size through ``core.files`` (a FIFO cannot hang them,
``/dev/zero`` cannot feed them without end) and bound what they *build* from it, not only its
bytes: a CSV is streamed row by row (the caller keeps numbers, never every row as strings),
with bounded fields and no unclosed quote; a YAML document is composed first (anchors stay
references) and refused when expanding its aliases would make more than ``MAX_YAML_NODES``
nodes, so 300 bytes of nested aliases cannot hang a reader. A UTF-8 byte-order mark (what
Excel writes) is read as nothing.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import MAX_INPUT_BYTES, read_text

MAX_FIELD_CHARS = 4096  # a field of ours is a number, an id or a metric name
MAX_YAML_NODES = 1_000_000  # nodes a YAML document may expand to (a run's config: ~1000)


def csv_rows(
    path: str | Path,
    what: str,
    header: list[str] | None = None,
    limit: int = MAX_INPUT_BYTES,
) -> tuple[list[str], Iterator[tuple[int, list[str]]]]:
    """The header of a CSV file and an iterator over its data rows as ``(line, fields)``, each
    field stripped, blank rows skipped, every row as wide as the header. With ``header`` the
    file's must equal it. Errors name ``file:line``."""
    path = Path(path)
    text = read_text(path, limit, what)
    reader = csv.reader(io.StringIO(text), strict=True)
    try:
        first = next(reader, None)
    except csv.Error as err:
        raise DataError(f"{path}:1", what, f"not CSV ({err})") from None
    found = [c.strip() for c in first] if first else []
    if not found or (header is not None and found != header):
        expected = ",".join(header) if header else "a header row"
        raise DataError(f"{path}:1", "header", f"{first if first else 'empty file'}", expected)
    return found, _data_rows(path, reader, len(found), what)


def _data_rows(path: Path, reader: Any, width: int, what: str) -> Iterator[tuple[int, list[str]]]:
    line = 1
    while True:
        try:
            row = next(reader, None)
        except csv.Error as err:  # an unclosed quote, a field past csv's own limit
            raise DataError(
                f"{path}:{reader.line_num}", what, f"not CSV ({err})", "closed quotes"
            ) from None
        if row is None:
            return
        line = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != width:
            raise DataError(f"{path}:{line}", "row", f"{len(row)} fields", f"{width}")
        long = next((c for c in row if len(c) > MAX_FIELD_CHARS), None)
        if long is not None:
            raise DataError(
                f"{path}:{line}",
                what,
                f"a field of {len(long)} characters",
                f"at most {MAX_FIELD_CHARS}",
            )
        yield line, [c.strip() for c in row]


def _expanded_size(node: yaml.Node, sizes: dict[int, int]) -> int:
    """How many nodes ``node`` makes once every alias is expanded (shared nodes counted at each
    use), computed once per distinct node, so it costs the size of the file, not of the result."""
    key = id(node)
    if key in sizes:
        return sizes[key]
    sizes[key] = MAX_YAML_NODES + 1  # a node that contains itself expands without end
    if isinstance(node, yaml.SequenceNode):
        size = 1 + sum(_expanded_size(child, sizes) for child in node.value)
    elif isinstance(node, yaml.MappingNode):
        size = 1 + sum(_expanded_size(k, sizes) + _expanded_size(v, sizes) for k, v in node.value)
    else:
        size = 1
    sizes[key] = min(size, MAX_YAML_NODES + 1)
    return sizes[key]


def check_yaml_text(text: str, source: str, what: str) -> None:
    """Refuse YAML whose aliases would expand past ``MAX_YAML_NODES`` nodes (or that is not
    YAML), before anything loads it."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as err:
        raise DataError(source, what, f"not YAML ({str(err).splitlines()[0]})") from None
    except RecursionError:
        raise DataError(source, what, "nested too deeply", "a config") from None
    if node is not None and _expanded_size(node, {}) > MAX_YAML_NODES:
        raise DataError(
            source,
            what,
            f"its aliases expand to more than {MAX_YAML_NODES} nodes",
            "a config without alias bombs",
        )


def read_yaml(path: str | Path, what: str, limit: int = 16 << 20) -> Any:
    """A YAML document of a regular file of at most ``limit`` bytes, checked by
    ``check_yaml_text`` before it is loaded (plain Python values, no tags)."""
    path = Path(path)
    text = read_text(path, limit, what)
    check_yaml_text(text, str(path), what)
    try:
        return yaml.safe_load(text)
    except (yaml.YAMLError, RecursionError) as err:
        raise DataError(str(path), what, f"not YAML ({str(err).splitlines()[0]})") from None
