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
import dataclasses
import json
import math
import os
import re
import select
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
        if isinstance(value, tuple):                                   # a named tuple: its fields, readable
            return {"$o": {k: self.encode(v, depth + 1) for k, v in zip(value._fields, value, strict=True)}}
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
