"""Case files: TOML text read, bounded and validated into a :class:`~orchestrator.case.schema.Case`
(every problem named with its field, its value and what is allowed), and written back."""
from __future__ import annotations

import re
import stat
import tomllib
from pathlib import Path

import pydantic
from pydantic import BaseModel

from orchestrator.case.schema import Case

MAX_CASE_BYTES = 256 * 1024  # a case file is a few kB
MAX_MESSAGES = 20            # problems listed before "... and N more"


class CaseError(ValueError):
    """A case file that cannot be run; ``messages`` lists the problems found (at most
    MAX_MESSAGES, then how many more)."""

    def __init__(self, messages: list[str]):
        if len(messages) > MAX_MESSAGES:
            messages = messages[:MAX_MESSAGES] + [f"... and {len(messages) - MAX_MESSAGES} more problems"]
        super().__init__("\n".join(messages))
        self.messages = messages


def _field_unit(loc: list[str]) -> str | None:
    model = Case
    for key in loc:
        field = getattr(model, "__fields__", {}).get(key)
        if field is None:
            return None
        if isinstance(field.type_, type) and issubclass(field.type_, BaseModel):
            model = field.type_
        else:
            return field.field_info.extra.get("unit")
    return None


def _describe(error: dict, raw: dict) -> str:
    """One line per problem: the field, the value as written, what is allowed."""
    loc = [str(x) for x in error["loc"] if x != "__root__"]
    where = ".".join(loc) if loc else "case"
    value = raw
    for key in loc:
        value = value.get(key) if isinstance(value, dict) else None
    kind, msg = error["type"], error["msg"]
    if kind == "value_error.extra":
        return f"{where}: unknown key (not part of the case format)"
    if kind == "value_error.missing":
        return f"{where}: required field is missing"
    unit = _field_unit(loc)
    if kind.startswith("value_error.number.") and unit:
        msg += f" (in {unit}, SI)"
    if loc and value is not None and not isinstance(value, dict):
        return f"{where} = {value!r}: {msg}"
    return f"{where}: {msg}"


def parse_case(data: dict) -> Case:
    try:
        return Case.parse_obj(data)
    except pydantic.ValidationError as e:
        raise CaseError([_describe(err, data) for err in e.errors()]) from None


def load_case(path: str | Path) -> Case:
    """Read and validate a case file; raises :class:`CaseError` with every problem (or
    one line on a file that is not a case file; the caller names the file)."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise CaseError(["no such case file"]) from None
    except OSError as e:
        raise CaseError([f"cannot be read ({e.strerror})"]) from None
    if stat.S_ISDIR(info.st_mode):
        raise CaseError(["is a folder, not a case file"])
    if not stat.S_ISREG(info.st_mode):
        raise CaseError(["not a regular file (a case file is a TOML text file)"])
    if info.st_size > MAX_CASE_BYTES:
        raise CaseError([f"{info.st_size:,} bytes; a case file is at most {MAX_CASE_BYTES // 1024} kB"])
    try:
        raw = path.read_bytes()[:MAX_CASE_BYTES + 1]
        text = raw.decode("utf-8")
    except OSError as e:
        raise CaseError([f"cannot be read ({e.strerror})"]) from None
    except UnicodeDecodeError as e:
        raise CaseError([f"not UTF-8 text (byte 0x{raw[e.start]:02x} at position {e.start})"]) from None
    if len(raw) > MAX_CASE_BYTES:
        raise CaseError([f"more than {MAX_CASE_BYTES // 1024} kB; a case file is a few kB"])
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError([f"not valid TOML: {_toml_problem(e, text)}"]) from None
    except RecursionError:
        raise CaseError(["not a case file: values nested too deeply"]) from None
    return parse_case(data)


def _toml_problem(error: tomllib.TOMLDecodeError, text: str) -> str:
    """tomllib's message, with the key a "cannot overwrite" names."""
    message = str(error)
    line = re.search(r"at line (\d+)", message)
    if message.startswith("Cannot overwrite a value") and line:
        key = text.splitlines()[int(line.group(1)) - 1].split("=", 1)[0].strip()
        return f"{key} is given twice ({message})"
    return message


def dump_case(data: dict) -> str:
    """A case dict (top-level values and one level of sections) as TOML text."""
    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        return repr(v)
    lines = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    for k, v in data.items():
        if isinstance(v, dict):
            lines += ["", f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"
