"""URScript: the programs the ``ur`` backend sends, and the small parser the fake CB3
controller runs them with.

A program is ``def name():`` + indented body + ``end``; sending a new program over
the secondary interface (port 30002) replaces the running one. Every program the
backend sends marks its progress in two RTDE output registers so that the client
knows *which* program finished (the RTDE ``runtime_state`` alone cannot tell a
finished zero-length move from one that never started)::

    def eyegrasp_17():
      set_tcp(p[0.0, 0.0, 0.135, 0.0, 0.0, 0.0])
      write_output_integer_register(0, 17)    # started
      movej([0.1, -1.57, 1.57, -1.57, -1.57, 0.0], a=1.4, v=1.05, t=0, r=0)
      write_output_integer_register(1, 17)    # finished
    end

Poses are ``p[x, y, z, rx, ry, rz]`` in the controller's base frame, which is the DH
base of :mod:`eyegrasp.kinematics` (not ROS's ``base_link``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from eyegrasp.transforms import T_to_ur_pose

START_REGISTER = 0
DONE_REGISTER = 1


def _num(x: float) -> str:
    return f"{float(x):.10g}"


def vector(q: np.ndarray) -> str:
    return "[" + ", ".join(_num(x) for x in q) + "]"


def pose(T: np.ndarray) -> str:
    return "p" + vector(T_to_ur_pose(T))


def program(name: str, body: list[str]) -> str:
    if not re.fullmatch(r"[A-Za-z_]\w*", name):
        raise ValueError(f"invalid URScript program name {name!r}")
    return f"def {name}():\n" + "".join(f"  {line}\n" for line in body) + "end\n"


def _marked(pid: int, T_flange_tcp: np.ndarray | None, motion: str) -> str:
    body = []
    if T_flange_tcp is not None:
        body.append(f"set_tcp({pose(T_flange_tcp)})")
    body += [
        f"write_output_integer_register({START_REGISTER}, {pid})",
        motion,
        f"write_output_integer_register({DONE_REGISTER}, {pid})",
    ]
    return program(f"eyegrasp_{pid}", body)


def movej_program(pid: int, q: np.ndarray, a: float, v: float, t: float = 0.0,
                  T_flange_tcp: np.ndarray | None = None) -> str:
    return _marked(pid, T_flange_tcp,
                   f"movej({vector(q)}, a={_num(a)}, v={_num(v)}, t={_num(t)}, r=0)")


def movel_program(pid: int, T_base_tcp: np.ndarray, a: float, v: float, t: float = 0.0,
                  T_flange_tcp: np.ndarray | None = None) -> str:
    return _marked(pid, T_flange_tcp,
                   f"movel({pose(T_base_tcp)}, a={_num(a)}, v={_num(v)}, t={_num(t)}, r=0)")


def stop_program(pid: int, deceleration: float) -> str:
    return _marked(pid, None, f"stopj({_num(deceleration)})")


# --- parsing (the fake controller) -----------------------------------------------------
class ScriptError(ValueError):
    """The controller could not compile the program (URScript syntax / unknown call)."""


@dataclass
class Pose:
    values: list[float]


@dataclass
class Statement:
    func: str
    args: list[Any] = field(default_factory=list)
    kwargs: dict[str, Any] = field(default_factory=dict)


KNOWN = {
    "movej", "movel", "stopj", "stopl", "set_tcp", "textmsg", "write_output_integer_register",
    "sync", "sleep",
}


def _split_top(s: str) -> list[str]:
    parts, depth, cur = [], 0, ""
    for ch in s:
        if ch in "[(":
            depth += 1
        elif ch in "])":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        parts.append(cur.strip())
    return parts


def _value(tok: str) -> Any:
    tok = tok.strip()
    if tok.startswith("p[") and tok.endswith("]"):
        return Pose([float(x) for x in _split_top(tok[2:-1])])
    if tok.startswith("[") and tok.endswith("]"):
        return [float(x) for x in _split_top(tok[1:-1])]
    if tok.startswith('"') and tok.endswith('"'):
        return tok[1:-1]
    if tok in ("True", "False"):
        return tok == "True"
    try:
        return float(tok) if any(c in tok for c in ".eE") else int(tok)
    except ValueError:
        raise ScriptError(f"cannot parse value {tok!r}") from None


_CALL = re.compile(r"^([A-Za-z_]\w*)\s*\((.*)\)\s*$")


def parse_statement(line: str) -> Statement:
    m = _CALL.match(line.strip())
    if not m:
        raise ScriptError(f"syntax error: {line.strip()!r}")
    func, inner = m.group(1), m.group(2)
    if func not in KNOWN:
        raise ScriptError(f"unknown function {func!r}")
    st = Statement(func)
    for part in _split_top(inner):
        if re.match(r"^[A-Za-z_]\w*\s*=", part) and not part.startswith("p["):
            k, v = part.split("=", 1)
            st.kwargs[k.strip()] = _value(v)
        else:
            st.args.append(_value(part))
    return st


def parse_program(text: str) -> tuple[str, list[Statement]]:
    """(name, statements) of a ``def``-program, or of a bare statement line."""
    lines = [ln.split("#", 1)[0].rstrip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln.strip()]
    if not lines:
        raise ScriptError("empty program")
    head = re.match(r"^def\s+([A-Za-z_]\w*)\s*\(\s*\)\s*:\s*$", lines[0].strip())
    if head is None:
        if len(lines) != 1:
            raise ScriptError("a multi-line program must be 'def name():' ... 'end'")
        return "<line>", [parse_statement(lines[0])]
    if lines[-1].strip() != "end":
        raise ScriptError(f"program {head.group(1)!r} has no 'end'")
    body = lines[1:-1]
    for ln in body:
        if not ln.startswith((" ", "\t")):
            raise ScriptError(f"program body must be indented: {ln!r}")
    return head.group(1), [parse_statement(ln) for ln in body]
