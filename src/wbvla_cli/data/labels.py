"""Primitive label files: CSV or JSON rows of (video, start, end, primitive).

CSV needs a header naming the columns ``video``, ``start``, ``end``, ``primitive`` (``start_s``/``end_s``
also work). JSON is a list of objects with those keys, or ``{"labels": [...]}``. Times are seconds or
``[hh:]mm:ss[.fff]``. Any bad row is one error naming the file and the row.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path

from wbvla_cli.data import primitives as P
from wbvla_cli.errors import ConfigError


@dataclass(frozen=True)
class LabelRow:
    video: str
    start: float
    end: float
    primitive: str
    row: int  # CSV line number or JSON list position (1-based)


def _time(value: object) -> float:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    text = str(value).strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) > 3:
            raise ValueError(text)
        secs = 0.0
        for part in parts:
            secs = secs * 60.0 + float(part)
        return secs
    return float(text)


def _row(raw: dict, where: str, n: int) -> LabelRow:
    keys = {str(k).strip().lower(): v for k, v in raw.items() if k is not None}
    missing = [k for k in ("video", "primitive") if not str(keys.get(k) or "").strip()]
    start = keys.get("start", keys.get("start_s"))
    end = keys.get("end", keys.get("end_s"))
    if start is None or str(start).strip() == "":
        missing.append("start")
    if end is None or str(end).strip() == "":
        missing.append("end")
    if missing:
        raise ConfigError(f"{where} row {n}: missing {', '.join(missing)}")
    try:
        t0, t1 = _time(start), _time(end)
    except ValueError:
        raise ConfigError(
            f"{where} row {n}: start and end must be seconds or mm:ss (got {start!r}, {end!r})"
        ) from None
    if not (t0 >= 0 and t1 > t0):
        raise ConfigError(f"{where} row {n}: need 0 <= start < end (got start {t0:g}, end {t1:g})")
    try:
        prim = P.normalize(str(keys["primitive"]))
    except ConfigError as e:
        raise ConfigError(f"{where} row {n}: {e}") from None
    return LabelRow(str(keys["video"]).strip(), t0, t1, prim, n)


def read_labels(path: str | os.PathLike[str]) -> list[LabelRow]:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise ConfigError(f"label file not found: {p}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"label file {p} cannot be read: {e}") from None
    rows: list[LabelRow] = []
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"label file {p} is not valid JSON: {e.msg} (line {e.lineno})") from None
        if isinstance(data, dict):
            data = data.get("labels")
        if not isinstance(data, list):
            raise ConfigError(f"label file {p} must hold a list of rows (or {{'labels': [...]}})")
        for i, raw in enumerate(data, start=1):
            if not isinstance(raw, dict):
                raise ConfigError(f"{p.name} row {i}: expected an object with video, start, end, primitive")
            rows.append(_row(raw, p.name, i))
    else:
        reader = csv.DictReader(text.splitlines())
        fields = {str(f).strip().lower() for f in (reader.fieldnames or [])}
        need = {"video", "primitive"}
        if not need <= fields or not ({"start", "start_s"} & fields) or not ({"end", "end_s"} & fields):
            raise ConfigError(f"label file {p} needs a header with video, start, end, primitive")
        for raw in reader:
            line = reader.line_num
            if not any(str(v or "").strip() for v in raw.values()):
                continue
            rows.append(_row(raw, p.name, line))
    if not rows:
        raise ConfigError(f"label file {p} has no rows")
    return rows


def rows_for(rows: list[LabelRow], video: Path) -> list[LabelRow]:
    """The rows naming ``video``: by the path as given, its resolved path, or its file name."""
    full = str(video.resolve())
    out = []
    for r in rows:
        rp = Path(r.video)
        if r.video in (str(video), video.name) or (rp.is_absolute() and str(rp.resolve()) == full):
            out.append(r)
        elif not rp.is_absolute() and str(rp) == video.name:
            out.append(r)
        elif not rp.is_absolute() and (Path.cwd() / rp).resolve() == video.resolve():
            out.append(r)
    return sorted(out, key=lambda r: r.start)
