"""The proxy's observer hook: how a recorder (agentcomm.record) sees everything the channel
proxy handles, without the proxy knowing anything about MCAP.

The proxy calls these methods from its event loop, in order, for every episode it runs.  All
arguments are the library's own objects (no copies are made for a no-op observer):

* ``on_episode_start(episode, seed, settings)``  -- ``settings`` is the ChannelSettings dict,
  before the first step of the episode;
* ``on_raw(key, payload)``                        -- every message received on ``tx/*`` (wire
  bytes as they arrived, also the malformed ones), and every message the proxy publishes on
  ``rx/<receiver>``;
* ``on_transmit(episode, step, tx, topology)``    -- the channel's decision for every copy sent
  at ``step`` (:class:`agentcomm.channel.core.Transmission`, arrays (1, L, C));
* ``on_deliver(episode, step, delivery, topology)`` -- what every link hands its receiver at
  ``step`` (:class:`agentcomm.channel.core.Delivery`, arrays (1, L[, D]));
* ``on_truth(episode, step, truth)``              -- the environment's ground truth after the
  step (a small dict of lists: ``pos``, ``goals``, ``progress`` or ``objects``, ``team``);
  only sent when the observer's ``wants_truth`` is true;
* ``on_episode_end(episode, load)``               -- the proxy's load counters of the episode;
* ``close()``                                     -- once, when the proxy exits (also on errors).

An observer is loaded with ``agentcomm proxy --observer package.module:factory`` (the factory
is called with ``run=<run id>`` and ``path=<--record value or None>``) or with ``--record
PATH``, which uses ``agentcomm.record.make_proxy_observer``.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol, runtime_checkable


@runtime_checkable
class ProxyObserver(Protocol):
    wants_truth: bool

    def on_episode_start(self, episode: int, seed: int, settings: dict[str, Any]) -> None: ...
    def on_raw(self, key: str, payload: bytes) -> None: ...
    def on_transmit(self, episode: int, step: int, tx: Any, topology: Any) -> None: ...
    def on_deliver(self, episode: int, step: int, delivery: Any, topology: Any) -> None: ...
    def on_truth(self, episode: int, step: int, truth: dict[str, Any]) -> None: ...
    def on_episode_end(self, episode: int, load: dict[str, Any]) -> None: ...
    def close(self) -> None: ...


class NullObserver:
    """The default: observes nothing, costs nothing."""

    wants_truth = False

    def on_episode_start(self, episode, seed, settings) -> None:
        pass

    def on_raw(self, key, payload) -> None:
        pass

    def on_transmit(self, episode, step, tx, topology) -> None:
        pass

    def on_deliver(self, episode, step, delivery, topology) -> None:
        pass

    def on_truth(self, episode, step, truth) -> None:
        pass

    def on_episode_end(self, episode, load) -> None:
        pass

    def close(self) -> None:
        pass


def load_observer(spec: str | None, record: str | None, run: str) -> ProxyObserver:
    """The observer named by ``--observer`` / ``--record``, or the no-op one."""
    if spec is None and record is None:
        return NullObserver()
    if spec is None:
        spec = "agentcomm.record:make_proxy_observer"
    mod_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ValueError(f"cannot import {mod_name!r} for the proxy observer: {exc}") from None
    factory = getattr(module, attr or "make_proxy_observer", None)
    if factory is None:
        raise ValueError(f"{mod_name!r} has no {attr or 'make_proxy_observer'!r}: recording "
                         "needs a factory returning a ProxyObserver (agentcomm/protocol/hooks.py)")
    obs = factory(run=run, path=record)
    for name in ("on_episode_start", "on_raw", "on_transmit", "on_deliver", "on_truth",
                 "on_episode_end", "close"):
        if not callable(getattr(obs, name, None)):
            raise ValueError(f"observer from {spec} lacks {name}() "
                             "(see agentcomm/protocol/hooks.py)")
    if not hasattr(obs, "wants_truth"):
        obs.wants_truth = True
    return obs
