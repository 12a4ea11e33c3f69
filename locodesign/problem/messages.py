"""pydantic's validation errors as one line in the user's words: ``key: what is wrong``.

The key is the path in the problem file (``design[2].R``, ``plant.k[1]``), never
pydantic's internals (a union member's type tag, a method tag); the value is
echoed in TOML's words and clipped, so no error line carries a huge array.
"""

from __future__ import annotations

import re

from pydantic import ValidationError

from ..errors import ProblemError, clip
from .specs import REGISTRY, SECTIONS, methods, problem_model


def first_error(error: ValidationError, data: dict) -> ProblemError:
    """The first pydantic error as one ``key: what is wrong`` line.

    A union (``Q`` a number, a list or a matrix) reports one error per member;
    the one that got deepest into the value says most (``Q[0]`` is not finite).
    """
    errors = error.errors()
    first = _key_path(_without_method(errors[0]["loc"]))
    same_key = [e for e in errors if _key_path(_without_method(e["loc"])).startswith(first)]
    err = max(same_key, key=lambda e: len(_key_path(_without_method(e["loc"]))))
    loc = _without_method(err["loc"])
    key = _key_path(loc)
    kind = err["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_keys(loc[:-1], data)
        msg = "unknown key" + (f"; expected one of: {', '.join(allowed)}" if allowed else "")
    elif kind in ("union_tag_invalid", "union_tag_not_found"):
        key = _key_path(loc + ["method"]) if kind == "union_tag_invalid" else key + ".method"
        got = err.get("input", {}).get("method") if isinstance(err.get("input"), dict) else None
        msg = (f"unknown method {got!r}; " if got is not None else "missing; ") + "expected one of: " + ", ".join(
            methods())
    elif kind == "missing":
        msg = "missing (required)"
    else:
        text = err["msg"].removeprefix("Value error, ")
        msg = f"{text[0].lower()}{text[1:]}, got {_shown(err['input'])}" if "input" in err and not isinstance(
            err["input"], dict) else text
    return ProblemError(msg, key=key)


def _without_method(loc) -> list:
    """A discriminated union puts the method tag into the path (``design.0.lqr.Q``): drop it."""
    loc = list(loc)
    if len(loc) >= 3 and loc[0] == "design" and isinstance(loc[1], int) and loc[2] in REGISTRY:
        del loc[2]
    return loc


def _shown(value) -> str:
    """A value as an error line echoes it, in TOML's words and at most a few dozen characters."""
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, str):
        return f"{clip(repr(value), 40)} (a string)"
    if isinstance(value, list):
        return f"an array of {len(value)}: {clip(repr(value), 40)}"
    return clip(repr(value), 40)


# pydantic names the member of a union in the error path ("float", "list[float]",
# "constrained-float", "literal['max-damping']"); those are types, not keys.
_TYPE_TAG = re.compile(r"^(float|int|str|bool|none|constrained-\w+|function-\w+|(list|dict|literal|nullable|union|"
                       r"tagged-union)\[.*\])$")


def _key_path(loc) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif _TYPE_TAG.match(str(part)):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def _allowed_keys(loc, data) -> list[str]:
    if not loc:
        return list(problem_model().model_fields)
    if loc[0] in SECTIONS and len(loc) == 1:
        return list(SECTIONS[loc[0]].model_fields)
    if loc[0] == "design" and len(loc) == 2:
        try:
            method = data["design"][loc[1]]["method"]
            return list(REGISTRY[method].model_fields)
        except (KeyError, IndexError, TypeError):
            return []
    return []
