"""Reading a saved Rerun recording back in the telemetry tests: chunks per entity, a component's values."""

from __future__ import annotations


def values(chunks, name: str) -> list:
    """Every value of the component column ``name`` (e.g. ``"Points3D:positions"``) in ``chunks``, in order."""
    out = []
    for c in chunks:
        b = c.to_record_batch()
        if name in b.schema.names:
            out.extend(b.column(name).to_pylist())
    return out
