"""What crosses the sandbox's boundary: plain data as JSON lines, never a pickle.

Both sides (the trusted grader and the learner's sandboxed process) hold an :class:`Endpoint` on a pair of
pipes. A value is sent as JSON: numbers, strings, lists, tuples, dicts, sets, numpy arrays of numbers (their
bytes in base64, dtype from a short list), dataclasses as records. Anything else (the learner's function or
class, the check's callback) stays where it lives and is sent as a reference the other side calls through
a :class:`Remote`. The trusted side serves only calls of what it handed out and public attributes that are
plain data or its own bound methods. Every read has a deadline and a size cap; a message that breaks the
format is the learner's error (:class:`WireError`), never a crash of the grader.
"""

from __future__ import annotations

import base64
import importlib
import dataclasses
import json
import math
import os
import re
import select
import sys
import time
import types

import numpy as np

MAX_MESSAGE = 64 * 2**20
MAX_DEPTH = 64
DTYPES = {"<f8", "<f4", "<i8", "<i4", "<i2", "|i1", "<u8", "<u4", "<u2", "|u1", "|b1"}


class WireError(Exception):
    """The other side sent what the format does not allow, too much, or nothing in time."""


class WireTimeout(BaseException):
    """No answer before the deadline (a ``BaseException``: a learner's ``except Exception`` lets it by)."""


class Remote:
    """Something that lives on the other side: calling it, or reading a public attribute, asks there."""

    def __init__(self, endpoint, ref: int, name: str):
        object.__setattr__(self, "_endpoint", endpoint)
        object.__setattr__(self, "_ref", ref)
        object.__setattr__(self, "__name__", name)

    def __call__(self, *args, **kwargs):
        return self._endpoint.request({"op": "call", "ref": self._ref, "args": args, "kwargs": kwargs})

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return self._endpoint.request({"op": "getattr", "ref": self._ref, "name": name})

    def __repr__(self):
        return f"<{self.__name__} in the sandbox>"


class Record(tuple):
    """A named tuple that came over the wire: a tuple whose fields are also attributes."""

    def __new__(cls, fields, values):
        self = super().__new__(cls, values)
        self._names = dict(zip(fields, range(len(values)), strict=True))
        return self

    def __getattr__(self, name):
        names = self.__dict__.get("_names", {})
        if name in names:
            return self[names[name]]
        raise AttributeError(name)


#: the sympy names an expression may be rebuilt from (never ``sympify``: that is ``eval``)
SYMPY = {"Add", "Mul", "Pow", "Symbol", "Integer", "Rational", "Float", "sin", "cos", "tan", "atan", "atan2",
         "asin", "acos", "sqrt", "exp", "log", "Abs", "sign", "Matrix", "pi", "E", "Max", "Min", "Piecewise"}


def _symbolic(value, encode):
    """A sympy expression or matrix as a tree of whitelisted names, else ``None``."""
    sympy = sys.modules.get("sympy")
    if sympy is None:
        return None
    if isinstance(value, sympy.MatrixBase):
        return {"$sm": [value.rows, value.cols, [_symbolic(v, encode) or encode(v) for v in value]]}
    if not isinstance(value, sympy.Basic):
        return None
    if isinstance(value, sympy.Symbol):
        return {"$sy": ["Symbol", value.name, {k: bool(v) for k, v in value.assumptions0.items() if v is not None}]}
    if isinstance(value, sympy.Integer):
        return {"$sy": ["Integer", int(value)]}
    if isinstance(value, sympy.Rational):
        return {"$sy": ["Rational", int(value.p), int(value.q)]}
    if isinstance(value, sympy.Float):
        return {"$sy": ["Float", str(value)]}
    if value is sympy.pi or value is sympy.E:
        return {"$sy": ["pi" if value is sympy.pi else "E"]}
    if isinstance(value, (sympy.Add, sympy.Mul, sympy.Pow, sympy.Function)) and type(value).__name__ in SYMPY:
        args = [_symbolic(a, encode) for a in value.args]
        return None if any(a is None for a in args) else {"$sy": [type(value).__name__, *args]}
    return None


def _from_symbolic(tag, body, decode):
    sympy = importlib.import_module("sympy")
    if tag == "$sm":
        rows, cols, entries = body if len(body) == 3 else (None, None, None)
        if not (isinstance(rows, int) and isinstance(cols, int) and isinstance(entries, list)
                and rows * cols == len(entries)):
            raise WireError("a symbolic matrix whose shape does not fit its entries")
        return sympy.Matrix(rows, cols, [decode(e) for e in entries])
    name, *args = body if body else ("",)
    if name not in SYMPY:
        raise WireError(f"a symbolic expression with {str(name)[:40]!r}, which the grader does not rebuild")
    if name == "Symbol" and len(args) == 2 and isinstance(args[0], str) and isinstance(args[1], dict) \
            and all(isinstance(k, str) and re.fullmatch(r"[a-z_]{1,30}", k) and isinstance(v, bool)
                    for k, v in args[1].items()):
        return sympy.Symbol(args[0][:100], **args[1])
    if name == "Integer" and len(args) == 1 and isinstance(args[0], int):
        return sympy.Integer(args[0])
    if name == "Rational" and len(args) == 2 and all(isinstance(a, int) for a in args) and args[1]:
        return sympy.Rational(args[0], args[1])
    if name == "Float" and len(args) == 1 and isinstance(args[0], str) and re.fullmatch(r"[-+0-9.eE]{1,60}", args[0]):
        return sympy.Float(args[0])
    if name in ("pi", "E") and not args:
        return getattr(sympy, name)
    if name in ("Symbol", "Integer", "Rational", "Float", "pi", "E", "Matrix"):
        raise WireError("a symbolic atom of the wrong form")
    return getattr(sympy, name)(*[decode(a) for a in args])


def _exception_type(name: str) -> type:
    clean = re.sub(r"\W", "", str(name))[:60] or "Error"
    if clean == "NotImplementedError":
        return NotImplementedError
    return type(clean if clean[0].isalpha() else "Error" + clean, (Exception,), {})


class Endpoint:
    """One side of the pipes: ``request`` sends and waits for the answer, serving the other side meanwhile."""

    def __init__(self, rfd: int, wfd: int, trusted: bool):
        self.rfd, self.wfd, self.trusted = rfd, wfd, trusted
        self.buffer = b""
        self.objects: dict[int, object] = {}
        self.deadline: float | None = None
        self.timed_out = False

    # ------------------------------------------------------------------ values
    def encode(self, value, depth=0):
        if depth > MAX_DEPTH:
            raise WireError("a value nested too deeply")
        if value is None or isinstance(value, (bool, str)):
            return value
        if isinstance(value, (int, np.integer)) and not isinstance(value, np.bool_):
            return int(value)
        if isinstance(value, (float, np.floating)):
            v = float(value)
            return v if math.isfinite(v) else {"$f": repr(v)}
        if isinstance(value, np.bool_):
            return bool(value)
        if isinstance(value, np.ndarray) and value.dtype.str in DTYPES:
            data = np.ascontiguousarray(value)
            return {"$nd": [value.dtype.str, list(value.shape), base64.b64encode(data.tobytes()).decode()]}
        if isinstance(value, tuple) and not hasattr(value, "_fields"):
            return {"$t": [self.encode(v, depth + 1) for v in value]}
        if isinstance(value, tuple):                                   # a named tuple: a tuple with its fields
            return {"$nt": [[str(f) for f in value._fields], [self.encode(v, depth + 1) for v in value]]}
        symbolic = _symbolic(value, lambda v: self.encode(v, depth + 1))
        if symbolic is not None:
            return symbolic
        if isinstance(value, list):
            return [self.encode(v, depth + 1) for v in value]
        if isinstance(value, (set, frozenset)):
            return {"$s": [self.encode(v, depth + 1) for v in value]}
        if isinstance(value, dict):
            return {"$d": [[self.encode(k, depth + 1), self.encode(v, depth + 1)] for k, v in value.items()]}
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {"$o": {f.name: self.encode(getattr(value, f.name), depth + 1) for f in dataclasses.fields(value)}}
        if isinstance(value, types.SimpleNamespace):
            return {"$o": {k: self.encode(v, depth + 1) for k, v in vars(value).items()}}
        self.objects[id(value)] = value
        return {"$r": id(value), "name": str(getattr(value, "__name__", type(value).__name__))[:80]}

    def decode(self, value, depth=0):
        if depth > MAX_DEPTH:
            raise WireError("a value nested too deeply")
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        if isinstance(value, list):
            return [self.decode(v, depth + 1) for v in value]
        if not isinstance(value, dict) or len(value) not in (1, 2):
            raise WireError("not a value of the format")
        ((tag, body), *rest) = value.items()
        if tag == "$f" and body in ("nan", "inf", "-inf"):
            return float(body)
        if tag == "$nd" and isinstance(body, list) and len(body) == 3 and body[0] in DTYPES:
            dtype, shape, data = np.dtype(body[0]), body[1], base64.b64decode(str(body[2]), validate=True)
            if not (isinstance(shape, list) and all(isinstance(n, int) and n >= 0 for n in shape)) \
                    or math.prod(shape) * dtype.itemsize != len(data):
                raise WireError("an array whose shape does not fit its bytes")
            return np.frombuffer(data, dtype=dtype).reshape(shape).copy()
        if tag == "$t" and isinstance(body, list):
            return tuple(self.decode(v, depth + 1) for v in body)
        if tag == "$s" and isinstance(body, list):
            return {self.decode(v, depth + 1) for v in body}
        if tag == "$d" and isinstance(body, list) and all(isinstance(p, list) and len(p) == 2 for p in body):
            return {self.decode(k, depth + 1): self.decode(v, depth + 1) for k, v in body}
        if tag == "$nt" and isinstance(body, list) and len(body) == 2 and all(isinstance(b, list) for b in body) \
                and len(body[0]) == len(body[1]) and all(isinstance(f, str) for f in body[0]):
            return Record(body[0], [self.decode(v, depth + 1) for v in body[1]])
        if tag in ("$sy", "$sm") and isinstance(body, list):
            return _from_symbolic(tag, body, lambda v: self.decode(v, depth + 1))
        if tag == "$o" and isinstance(body, dict):
            return types.SimpleNamespace(**{str(k): self.decode(v, depth + 1) for k, v in body.items()})
        if tag == "$r" and isinstance(body, int):
            if body in self.objects:                                    # ours, handed out earlier
                return self.objects[body]
            return Remote(self, body, str(rest[0][1]) if rest else "object")
        raise WireError("not a value of the format")

    # ------------------------------------------------------------------ messages
    def send(self, message: dict) -> None:
        data = (json.dumps(message, allow_nan=False, separators=(",", ":")) + "\n").encode()
        view = memoryview(data)
        while view:
            n = os.write(self.wfd, view)
            view = view[n:]

    def receive(self) -> dict:
        while b"\n" not in self.buffer:
            if self.deadline is not None:
                left = self.deadline - time.monotonic()
                if left <= 0 or not select.select([self.rfd], [], [], left)[0]:
                    self.timed_out = True
                    raise WireTimeout()
            chunk = os.read(self.rfd, 1 << 20)
            if not chunk:
                raise WireError("the learner's process ended")
            self.buffer += chunk
            if len(self.buffer) > MAX_MESSAGE:
                raise WireError(f"the learner's process sent more than {MAX_MESSAGE // 2**20} MB at once")
        line, self.buffer = self.buffer.split(b"\n", 1)
        try:
            message = json.loads(line)
        except (ValueError, RecursionError):
            raise WireError("the learner's process sent something that is not JSON") from None
        if not isinstance(message, dict):
            raise WireError("the learner's process sent something that is not a message")
        return message

    def request(self, message: dict):
        message = {**message, "args": self.encode(tuple(message.get("args", ()))),
                   "kwargs": self.encode(dict(message.get("kwargs", {})))}
        self.send(message)
        while True:
            reply = self.receive()
            if "op" in reply:
                self.serve_one(reply)
            elif "ok" in reply:
                return self.decode(reply["ok"])
            elif "raised" in reply and isinstance(reply["raised"], dict):
                r = reply["raised"]
                raise _exception_type(r.get("type", "Error"))(str(r.get("message", ""))[:1000])
            else:
                raise WireError("the learner's process sent an answer of no known kind")

    def serve_one(self, message: dict) -> None:
        try:
            target = self.objects.get(message.get("ref"))
            if target is None:
                raise WireError("no such object")
            if message.get("op") == "call":
                args, kwargs = self.decode(message.get("args", [])), self.decode(message.get("kwargs", {}))
                if not isinstance(args, tuple) or not isinstance(kwargs, dict):
                    raise WireError("a call without arguments")
                value = target(*args, **{str(k): v for k, v in kwargs.items()})
            elif message.get("op") == "getattr" and isinstance(message.get("name"), str):
                name = message["name"]
                if name.startswith("_"):
                    raise AttributeError(name)
                value = getattr(target, name)
                if self.trusted and callable(value) and getattr(value, "__self__", None) is not target:
                    raise AttributeError(f"{name} is not available to the learner's code")
            else:
                raise WireError("no such operation")
            before = set(self.objects)
            encoded = self.encode(value)
            bound = message.get("op") == "getattr" and getattr(value, "__self__", None) is target
            if self.trusted and not bound and set(self.objects) - before:      # only what was handed out
                for key in set(self.objects) - before:
                    del self.objects[key]
                raise TypeError("the grader hands out plain data only")
            reply = {"ok": encoded}
        except (WireError, WireTimeout):
            raise
        except Exception as exc:  # the other side's error travels back as plain text
            reply = {"raised": {"type": type(exc).__name__, "message": " ".join(str(exc).split())[:1000]}}
        self.send(reply)
