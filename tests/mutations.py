"""Byte-level mutations of a valid file, for the fuzz tests of the decoder and the image path."""

from __future__ import annotations

__all__ = ["Mutation", "mutate"]

# (kind, position, bytes): kind is truncate, flip, insert, overwrite or delete; a position wraps around
# the data, so any integer is a place in it
Mutation = tuple[str, int, bytes]


def mutate(data: bytes, mutations: list[Mutation]) -> bytes:
    """``data`` with each mutation applied in turn (a flip XORs one byte with the blob's first)."""
    out = bytearray(data)
    for kind, position, blob in mutations:
        if not out:
            break
        i = position % len(out)
        if kind == "truncate":
            del out[i:]
        elif kind == "flip":
            out[i] ^= blob[0] or 0x01
        elif kind == "insert":
            out[i:i] = blob
        elif kind == "overwrite":
            out[i : i + len(blob)] = blob
        else:
            del out[i : i + len(blob)]
    return bytes(out)
