"""Typed records at the seams between the study layers: what the tuner runs with, the optimiser
states it checkpoints, the tuned gains' stability report and a sweep's summary.

A record is a frozen msgspec Struct whose JSON encoding is the file it is written to, key for key
(docs/spec.md §7). `builtins(record)` is what `_io.write_json` writes: NumPy arrays and scalars as
lists and numbers, NaN kept as a float (write_json writes it as null); `decode(data, kind)` reads
it back strictly: an unknown or a missing key, or a value of another type, is a
msgspec.ValidationError naming its key path. `record["key"]` reads a field by its JSON key, as code
written against the decoded JSON does.
"""
import msgspec
import numpy as np


class Record(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """A value written as JSON: frozen, unknown keys rejected when read back."""

    def __getitem__(self, key: str):
        for f in msgspec.structs.fields(self):
            if f.encode_name == key:
                value = getattr(self, f.name)
                if value is msgspec.UNSET:
                    break
                return value
        raise KeyError(key)


def encode_hook(obj):
    """NumPy and JAX arrays as lists, their scalars as numbers (msgspec's enc_hook)."""
    if isinstance(obj, np.generic) or hasattr(obj, "__array__"):
        arr = np.asarray(obj)
        return arr.item() if arr.ndim == 0 else arr.tolist()
    raise NotImplementedError(f"cannot write {type(obj).__name__} as JSON")


def builtins(record, enc_hook=encode_hook):
    """The record as dicts, lists, strings, numbers, booleans and None: what write_json takes."""
    return msgspec.to_builtins(record, enc_hook=enc_hook)


def decode(data, kind, dec_hook=None):
    """Decoded JSON (dicts and lists) as the record type `kind`, strictly."""
    return msgspec.convert(data, kind, dec_hook=dec_hook)
