"""A server-sent-events parser (the WHATWG ``text/event-stream`` format) over an
iterator of lines: ``id:``, ``event:``, multi-line ``data:``, comments (heartbeats)
and blank-line dispatch."""

from __future__ import annotations

import json
from typing import Iterable, Iterator, List, Optional

from .models import Event


def iter_events(lines: Iterable[str]) -> Iterator[Event]:
    """Yields one :class:`Event` per dispatched message that has an ``id``; comment
    lines (``: heartbeat``) and messages without data are skipped."""
    event_id: Optional[int] = None
    event_type = "message"
    data: List[str] = []
    for raw in lines:
        line = raw.rstrip("\r\n")
        if line == "":
            if data and event_id is not None:
                yield Event(id=event_id, event=event_type, data=json.loads("\n".join(data)))
            event_id, event_type, data = None, "message", []
            continue
        if line.startswith(":"):
            continue
        name, _, value = line.partition(":")
        if value.startswith(" "):
            value = value[1:]
        if name == "id":
            try:
                event_id = int(value)
            except ValueError:
                event_id = None
        elif name == "event":
            event_type = value
        elif name == "data":
            data.append(value)
