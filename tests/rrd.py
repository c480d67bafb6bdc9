"""Read a Rerun .rrd back for the tests (``rerun.chunk.RrdReader``; columns ``Archetype:field``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Row:
    """One logged row: its entity, whether static, its times ({timeline: int}) and components
    ({"Archetype:field": python value}); ``row_id`` orders rows in logging order."""

    entity: str
    static: bool
    times: dict
    data: dict
    row_id: bytes


def read_rows(path) -> list[Row]:
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rb = chunk.to_record_batch()
        kinds = {f.name: (f.metadata or {}).get(b"rerun:kind", b"").decode() for f in rb.schema}
        names = [n for n in rb.schema.names if n != "log_time"]
        cols = {n: rb.column(n).to_pylist() for n in names}
        for i in range(rb.num_rows):
            times = {n: cols[n][i] for n in names if kinds[n] == "index" and cols[n][i] is not None}
            data = {n: cols[n][i] for n in names if kinds[n] == "data"}
            rows.append(Row(chunk.entity_path, chunk.is_static, times, data, cols["rerun.controls.RowId"][i]))
    rows.sort(key=lambda r: r.row_id)
    return rows


def logged_at(rows: list[Row], entity: str, component: str, timeline: str, value: int):
    """The component as logged at exactly ``timeline = value`` (the last such row), or None."""
    hits = [r for r in rows if r.entity == entity and r.times.get(timeline) == value and component in r.data
            and r.data[component] is not None]
    return hits[-1].data[component] if hits else None


def static(rows: list[Row], entity: str, component: str):
    hits = [r for r in rows if r.entity == entity and r.static and component in r.data]
    return hits[-1].data[component] if hits else None


def times(rows: list[Row], timeline: str) -> set:
    return {r.times[timeline] for r in rows if timeline in r.times}


def entities(rows: list[Row]) -> set:
    return {r.entity for r in rows}


def rgba(packed) -> np.ndarray:
    """(N,) packed 0xRRGGBBAA colours -> (N, 4) uint8."""
    p = np.asarray(packed, np.uint64).reshape(-1)
    return np.stack([(p >> 24) & 255, (p >> 16) & 255, (p >> 8) & 255, p & 255], axis=1).astype(np.uint8)


def latest_at(rows: list[Row], entity: str, component: str, timeline: str, value: int):
    """The component as the viewer sees it at ``timeline = value``: the latest row at or before
    it (static rows count as earliest), or None."""
    hits = [r for r in rows if r.entity == entity and component in r.data and r.data[component] is not None
            and (r.static or r.times.get(timeline, value + 1) <= value)]
    if not hits:
        return None
    return max(hits, key=lambda r: (0 if r.static else 1, r.times.get(timeline, -1), r.row_id)).data[component]
