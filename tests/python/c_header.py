"""``include/diffwam/c_api.h`` read as the source of truth, for the tests that hold the Python
side to it: the function declarations, the statuses, the numeric defines and the structs' fields."""

from __future__ import annotations

import re
from ctypes import c_double, c_int, c_size_t, c_uint32
from pathlib import Path

HEADER = Path(__file__).resolve().parents[2] / "include" / "diffwam" / "c_api.h"
HEADER_TEXT = HEADER.read_text()


def strip_comments(text: str) -> str:
    return re.sub(r"//[^\n]*", " ", re.sub(r"/\*.*?\*/", " ", text, flags=re.S))


def parse_declarations(text: str) -> dict[str, tuple[str, list[str]]]:
    """``name -> (return type, [parameter declarations])`` of every ``DWM_API ... dwm_x(...);``."""
    code = strip_comments(text)
    declarations = {}
    for match in re.finditer(r"\bDWM_API\s+([^;(){}]*?)\b(dwm_\w+)\s*\(([^)]*)\)\s*;", code):
        restype, name, params = match.group(1).strip(), match.group(2), match.group(3).strip()
        declarations[name] = (restype, [] if params in ("", "void") else [" ".join(p.split()) for p in params.split(",")])
    uses = len(re.findall(r"\bDWM_API\b", code)) - len(re.findall(r"#\s*define\s+DWM_API\b", code))
    assert uses == len(declarations), f"{uses} DWM_API declarations in the header, {len(declarations)} parsed"
    return declarations


def struct_fields(text: str, c_name: str) -> list[str]:
    """The field names of ``typedef struct c_name { ... }``, in order."""
    body = re.search(r"typedef struct %s \{(.*?)\}" % c_name, strip_comments(text), flags=re.S)
    assert body, c_name
    return re.findall(r"(\w+)(?:\[\d+\])*\s*;", body.group(1))


DECLARATIONS = parse_declarations(HEADER_TEXT)
STATUS = {name: int(value) for name, value in re.findall(r"\b(DWM_(?:OK|E_\w+))\s*=\s*(-?\d+)", HEADER_TEXT)}
STATUS_NAMES = {value: name for name, value in STATUS.items()}
DEFINES = {
    name: float(value)
    for name, value in re.findall(r"#define\s+(DWM_\w+)\s+\(?(-?[0-9][0-9.eE+-]*)\)?(?!\s*<<)", HEADER_TEXT)
}
DEFINES.update({name: float(int(base) << int(shift))  # (1u << 24)
                for name, base, shift in re.findall(r"#define\s+(DWM_\w+)\s+\((\d+)u?\s*<<\s*(\d+)\)", HEADER_TEXT)})


SCALAR_CTYPES = {"int": c_int, "size_t": c_size_t, "double": c_double, "uint32_t": c_uint32}
"""The header's scalar C types and their ctypes (``void`` is a return type only: None)."""


def type_tokens(declaration: str) -> list[str]:
    """A declaration's tokens without ``const``, each ``*`` one of them: "const double* p_w"
    is ["double", "*", "p_w"]."""
    return re.sub(r"\bconst\b", " ", declaration).replace("*", " * ").split()
