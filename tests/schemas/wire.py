"""Editing a message's wire map in tests: a path may run into a column's array map
(``{dtype, shape, data}``), whose items it edits in place."""

from __future__ import annotations

from typing import Any

import numpy as np

DELETE = object()


def is_array(node: Any) -> bool:
    return isinstance(node, dict) and set(node) == {"dtype", "shape", "data"}


def wire_set(wire: dict, path: tuple, value: Any) -> None:
    """Set (or, with DELETE, remove) the value at `path`. Inside an array map the item is written
    into the array when `value` fits its dtype; otherwise the array becomes the equivalent list
    (the form a column takes for values of another type), holding `value`."""
    parent: Any = None
    node: Any = wire
    for key in path[:-1]:
        parent, node = node, node[key]
    last = path[-1]
    if is_array(node) and isinstance(last, int):
        arr = np.frombuffer(node["data"], node["dtype"]).copy()
        fits = {"f": (float, int), "i": (int,), "b": (bool,)}[arr.dtype.kind]
        if type(value) in fits and (arr.dtype.kind != "i" or -(2**63) <= value < 2**63):
            arr[last] = value
            node["data"] = arr.tobytes()
            return
        items = arr.tolist()
        items[last] = value
        parent[path[-2]] = items
        return
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
