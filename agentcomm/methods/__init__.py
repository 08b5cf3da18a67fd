"""Communication methods (SPEC.md §5), their registry, and loading a user's own method."""

from __future__ import annotations

import contextlib
import importlib
from typing import Any

from agentcomm.core import Method
from agentcomm.methods.adaptive import AdaptiveComm
from agentcomm.methods.base import NoComm
from agentcomm.methods.resilient import ResilientComm
from agentcomm.methods.simple import CompressedComm, EventTriggered, FullComm

METHODS: dict[str, type[Method]] = {
    "no-comm": NoComm, "full": FullComm, "compressed": CompressedComm,
    "event": EventTriggered, "resilient": ResilientComm, "adaptive": AdaptiveComm,
}


class MethodRaised(RuntimeError):
    """A user's own method raised (in ``__init__``, ``init_state``, ``encode`` or ``decode``).

    Carries the method spec, the phase and the exception (also ``__cause__``), so a command can
    report one line and show the traceback only when asked (``--debug``).
    """

    def __init__(self, method: str, phase: str, cause: BaseException) -> None:
        self.method, self.phase, self.cause = method, phase, cause
        super().__init__(f"method {method} raised in {phase}: {type(cause).__name__}: {cause}")


def _guard(obj: Method, spec: str) -> Method:
    """Wrap a user method's calls so an exception names the method and the phase."""
    for phase in ("init_state", "encode", "decode"):
        bound = getattr(obj, phase)

        def call(*args: Any, _f: Any = bound, _phase: str = phase, **kw: Any) -> Any:
            try:
                return _f(*args, **kw)
            except MethodRaised:
                raise
            except Exception as exc:
                raise MethodRaised(spec, _phase, exc) from exc

        with contextlib.suppress(AttributeError, TypeError):  # __slots__: left unguarded
            object.__setattr__(obj, phase, call)
    return obj


def make_method(spec: str, **params: Any) -> Method:
    """A method by registry name, or ``package.module:ClassName`` for a user's own (whose
    exceptions are raised as :class:`MethodRaised`)."""
    if spec in METHODS:
        return METHODS[spec](**params)
    if ":" not in spec:
        raise ValueError(f"unknown method {spec!r}; choose one of {', '.join(METHODS)}, "
                         "or give your own as package.module:ClassName")
    mod_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ValueError(f"cannot import module {mod_name!r} for method {spec!r}: {exc}. "
                         "Is it installed or on PYTHONPATH?") from None
    cls = getattr(module, attr, None)
    if cls is None:
        raise ValueError(f"module {mod_name!r} has no attribute {attr!r} (method {spec!r})")
    if isinstance(cls, type):
        try:
            obj = cls(**params)
        except (TypeError, ValueError):  # a bad --param: the method's own message says which
            raise
        except Exception as exc:
            raise MethodRaised(spec, "__init__", exc) from exc
    else:
        obj = cls
    if not isinstance(obj, Method):
        raise ValueError(f"{spec!r} is not an agentcomm.core.Method subclass "
                         "(implement encode, init_state and decode)")
    return _guard(obj, spec)


__all__ = ["METHODS", "MethodRaised", "make_method", "AdaptiveComm", "NoComm", "FullComm",
           "CompressedComm", "EventTriggered", "ResilientComm"]
