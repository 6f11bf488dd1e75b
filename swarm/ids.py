"""Robot id lists as written on a command line: ``0-21``, ``0,3,5``, ``0-3,7``."""

from __future__ import annotations


def parse_ids(text: str, flag: str = "--ids") -> tuple[int, ...]:
    """ "0-3,7" -> (0, 1, 2, 3, 7); raises ValueError naming ``flag`` on bad input."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                low, high = (int(v) for v in part.split("-", 1))
                if high < low:
                    raise ValueError
                ids.extend(range(low, high + 1))
            elif part:
                ids.append(int(part))
    except ValueError:
        raise ValueError(f"{flag}: expected e.g. '0-21' or '0,3,5', got {text!r}") from None
    if not ids or min(ids) < 0:
        raise ValueError(f"{flag}: expected non-negative ids, got {text!r}")
    return tuple(ids)
