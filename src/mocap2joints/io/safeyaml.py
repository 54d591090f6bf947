"""YAML input files read safely: bounded size, no duplicate keys, one-line errors.

Every YAML file the package reads (marker sets, hand parameters, ``manifest.yaml``)
goes through :func:`load_yaml`, which

* decodes the file as UTF-8 (a byte that is not names its offset);
* builds PyYAML's node graph with the safe loader (no ``!!python`` tags), then counts
  the nodes the document *expands* to, following aliases: an alias bomb (a few
  hundred bytes whose nested aliases expand to billions of nodes) is refused before
  anything is constructed (:data:`MAX_NODES`);
* refuses a mapping that repeats a key (PyYAML would keep the last one silently);
* turns parser errors into one line: the problem and its line and column.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from mocap2joints.errors import one_line

__all__ = ["MAX_NODES", "MAX_DEPTH", "MAX_BYTES", "load_yaml"]

#: Nodes a YAML input may expand to, aliases followed (the bundled 19-marker set has ~150).
MAX_NODES = 100_000
#: Nesting depth of a YAML input.
MAX_DEPTH = 100
#: Size of a YAML input file [bytes].
MAX_BYTES = 16 * 2**20


class _Loader(yaml.SafeLoader):
    """The safe loader, refusing duplicate mapping keys."""

    def construct_mapping(self, node, deep=False):  # noqa: D102 - PyYAML hook
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    hash(key)
                except TypeError:
                    continue  # PyYAML reports unhashable keys itself
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"duplicate key {key!r} (first on line {seen[key]}); "
                        "each key may appear once", key_node.start_mark)
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _expanded_size(root: yaml.Node, limit: int) -> int:
    """Nodes ``root`` expands to with every alias followed (stops counting past ``limit``)."""
    memo: dict[int, int] = {}
    active: set[int] = set()

    def size(node: yaml.Node, depth: int) -> int:
        key = id(node)
        if key in memo:
            return memo[key]
        if key in active or depth > MAX_DEPTH:  # an alias to itself expands forever
            return limit + 1
        active.add(key)
        n = 1
        if isinstance(node, yaml.SequenceNode):
            for child in node.value:
                n += size(child, depth + 1)
                if n > limit:
                    break
        elif isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                n += size(k, depth + 1) + size(v, depth + 1)
                if n > limit:
                    break
        active.discard(key)
        memo[key] = n
        return n

    return size(root, 0)


def _where(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    text = one_line(str(problem))
    if mark is not None:
        return f"line {mark.line + 1}, column {mark.column + 1}: {text}"
    return text


def load_yaml(path: str | Path, /, *, error: Callable[[str], Exception],
              what: str = "YAML file", with_node: bool = False) -> Any:
    """Read a YAML file (see the module docstring for what is refused).

    Parameters
    ----------
    path : str or Path
        The file.
    error : callable
        Makes the exception to raise from a one-line message (e.g. ``MarkerSetError``).
    what : str
        What the file is, for the messages ("marker set", "manifest").
    with_node : bool
        Also return the composed root node (for line numbers).

    Returns
    -------
    object or (object, yaml.Node or None)
        The document (``None`` when empty), and its node with ``with_node``.

    Raises
    ------
    Exception
        ``error(message)``: unreadable, not UTF-8, not YAML, too large, a duplicate key.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"cannot read {what}: {one_line(exc)}") from None
    if len(raw) > MAX_BYTES:
        raise error(f"{path}: {len(raw)} bytes is too large for a {what} "
                    f"(limit {MAX_BYTES})")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                    f"{exc.start}); save the {what} as UTF-8") from None
    try:
        loader = _Loader(text)
        try:
            node = loader.get_single_node()
            if node is not None and _expanded_size(node, MAX_NODES) > MAX_NODES:
                raise error(f"{path}: the {what} expands to more than {MAX_NODES} YAML nodes "
                            f"or nests deeper than {MAX_DEPTH} (nested or recursive aliases?); "
                            "write it out without '*' aliases")
            data = None if node is None else loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.YAMLError as exc:
        raise error(f"{path}: not a valid {what}: {_where(exc)}") from None
    except RecursionError:
        raise error(f"{path}: the {what} nests too deeply") from None
    return (data, node) if with_node else data
