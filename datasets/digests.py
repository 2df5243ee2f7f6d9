"""Content digests (format version 3): CRC-32 of each dataset's decoded rows and of the
attributes, stored as attributes, so damage that HDF5's per-chunk Fletcher-32 cannot see (the
chunk index: which rows a chunk holds) is found on read. See docs/format.md, "Digests".

The digest is zlib's CRC-32 (the gzip/PNG polynomial), from the standard library: it runs at
~2.7 GB/s here, so a read that decompresses frames costs about the same with it; it depends on
the order of the bytes, so swapped or moved chunks change it; and it is not a defence against
someone who edits a file on purpose (no unkeyed digest is: they can rewrite it too).
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np

DATA_DIGEST = "crc32"  # attribute of each dataset: CRC-32 of its rows, in order
ATTRS_DIGEST = "attrs_crc32"  # attribute of each episode group and of the root


def data_digest(rows: np.ndarray, value: int = 0) -> int:
    """CRC-32 of an array's values as little-endian bytes in C order (row after row);
    `value` is the CRC of the rows before these, so blocks of rows can be chained."""
    a = np.ascontiguousarray(rows)
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    return zlib.crc32(a.reshape(-1).view(np.uint8), value) & 0xFFFFFFFF


def plain_value(value: Any) -> Any:
    """An attribute value as plain JSON data (numpy scalars and arrays, bytes as text)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "backslashreplace")
    if isinstance(value, np.ndarray):
        return [plain_value(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return plain_value(value.item())
    if isinstance(value, (list, tuple)):
        return [plain_value(v) for v in value]
    return value


def canonical_attrs(attrs: Mapping[str, Any]) -> str:
    """The attributes (all but ATTRS_DIGEST) as one canonical JSON text: sorted keys, no
    spaces, non-ASCII escaped."""
    plain = {str(k): plain_value(v) for k, v in attrs.items() if k != ATTRS_DIGEST}
    return json.dumps(plain, sort_keys=True, separators=(",", ":"), default=repr)


def attrs_digest(attrs: Mapping[str, Any]) -> int:
    """CRC-32 of `canonical_attrs(attrs)` in UTF-8."""
    return zlib.crc32(canonical_attrs(attrs).encode()) & 0xFFFFFFFF


def stored_digest(attrs: Mapping[str, Any], key: str) -> int | str:
    """The digest stored under `key`, or a text saying why there is none usable."""
    try:
        value = plain_value(attrs[key])
    except KeyError:
        return f"no {key} attribute"
    except (OSError, RuntimeError, ValueError, TypeError):  # a damaged object header
        return f"the {key} attribute cannot be read"
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 0xFFFFFFFF:
        return f"{key} attribute {value!r} is not a CRC-32"
    return value


def mismatch(stored: int | str, computed: int, what: str) -> str | None:
    """The one-line problem when a stored digest (or why none is usable) does not match the
    computed one, else None. `what`: "contents" or "attributes"."""
    if isinstance(stored, str):
        return f"{stored}: its {what} cannot be checked (version 3 writes one)"
    if stored == computed:
        return None
    hint = (
        "the file's chunk index or data is damaged"
        if what == "contents"
        else "an attribute was changed or damaged"
    )
    found = f"crc32 {stored:08x} written, {computed:08x} read"
    return f"{what} differ from their digest ({found}): {hint}"
