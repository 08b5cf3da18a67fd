"""The proxy's observer hook: how a recorder (agentcomm.record) sees everything the channel
proxy handles, without the proxy knowing anything about MCAP.

The proxy calls these methods from its event loop, in order, for every episode it runs.  All
arguments are the library's own objects (no copies are made for a no-op observer):

* ``on_episode_spec(episode, spec)``             -- the episode's start message body (the
  :class:`~agentcomm.protocol.lockstep.EpisodeSpec` as a dict), first of all;
* ``on_episode_start(episode, seed, settings)``  -- ``settings`` is the ChannelSettings dict,
  before the first step of the episode;
* ``on_raw(key, payload)``                        -- every message received on ``tx/*`` (wire
  bytes as they arrived, also the malformed ones), every message the proxy publishes on
  ``rx/<receiver>``, and every role's rejection report (``ctl/rejected/<role>/<id>``);
* ``on_transmit(episode, step, tx, topology)``    -- the channel's decision for every copy sent
  at ``step`` (:class:`agentcomm.channel.core.Transmission`, arrays (1, L, C));
* ``on_deliver(episode, step, delivery, topology)`` -- what every link hands its receiver at
  ``step`` (:class:`agentcomm.channel.core.Delivery`, arrays (1, L[, D])); lockstep only;
* ``on_truth(episode, step, truth)``              -- the environment's ground truth after the
  step (a small dict of lists: ``pos``, ``goals``, ``progress`` or ``objects``, ``team``);
  only sent when the observer's ``wants_truth`` is true;
* ``on_result(episode, record)``                  -- the environment's result of the episode
  (the EpisodeRecord as a dict); only sent when ``wants_results`` is true;
* ``on_rejections(role, ident, report)``          -- a role's rejection counts by kind;
* ``on_episode_end(episode, load)``               -- the proxy's load counters of the episode;
* ``close()``                                     -- once, when the proxy exits (also on errors).

Every hook is required (:class:`NullObserver` is a base with no-ops to inherit from), so the
proxy calls them without probing.  One optional pair (issue 12): an observer with a true
``wants_decisions`` and ``on_decisions(episode, step, rows)`` gets what every agent and the
coordinator decided per step (the rows of ``/agentcomm/decisions``); the nodes report it only
when such an observer is there, so others cost nothing.  Optional for speed (issue 11):
``on_raw_frame(key, payloads)`` takes the messages of one ``tx`` sample, or of one receiver's
step, at once, and ``on_transmit_batch``/``on_deliver_batch(episodes, step, x, topology)``
take every row of a lockstep batch's step (``episodes[i]`` the episode of row ``i``, None
for a row to skip); without them the proxy makes the per-message and per-episode calls.

An observer is loaded with ``agentcomm proxy --observer package.module:factory`` (the factory
is called with ``run=<run id>`` and ``path=<--record value or None>``) or with ``--record
PATH``, which uses ``agentcomm.record.make_proxy_observer``.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol, runtime_checkable

#: Every hook of a ProxyObserver, checked when one is loaded.
HOOKS = ("on_episode_spec", "on_episode_start", "on_raw", "on_transmit", "on_deliver",
         "on_truth", "on_result", "on_rejections", "on_episode_end", "close")


@runtime_checkable
class ProxyObserver(Protocol):
    wants_truth: bool
    wants_results: bool

    def on_episode_spec(self, episode: int, spec: dict[str, Any]) -> None: ...
    def on_episode_start(self, episode: int, seed: int, settings: dict[str, Any]) -> None: ...
    def on_raw(self, key: str, payload: bytes) -> None: ...
    def on_transmit(self, episode: int, step: int, tx: Any, topology: Any) -> None: ...
    def on_deliver(self, episode: int, step: int, delivery: Any, topology: Any) -> None: ...
    def on_truth(self, episode: int, step: int, truth: dict[str, Any]) -> None: ...
    def on_result(self, episode: int, record: dict[str, Any]) -> None: ...
    def on_rejections(self, role: str, ident: str, report: dict[str, Any]) -> None: ...
    def on_control(self, record: dict[str, Any]) -> None: ...
    def on_episode_end(self, episode: int, load: dict[str, Any]) -> None: ...
    def close(self) -> None: ...


class NullObserver:
    """The default: observes nothing, costs nothing (and a base for partial observers)."""

    wants_truth = False
    wants_results = False

    def on_episode_spec(self, episode, spec) -> None:
        pass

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

    def on_result(self, episode, record) -> None:
        pass

    def on_control(self, record) -> None:
        pass

    def on_rejections(self, role, ident, report) -> None:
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
    missing = [name for name in HOOKS if not callable(getattr(obs, name, None))]
    missing += [f for f in ("wants_truth", "wants_results") if not hasattr(obs, f)]
    if missing:
        raise ValueError(f"observer from {spec} lacks {', '.join(missing)} (subclass "
                         "agentcomm.protocol.hooks.NullObserver; see that module)")
    return obs
