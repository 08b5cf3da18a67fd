"""The live view: a WebSocket client speaking Foxglove's protocol subscribes to the scene
channel of a recorder serving live and receives its messages (foxglove-sdk: `.[live]`)."""

from __future__ import annotations

import asyncio
import json
import threading

import pytest
from typer.testing import CliRunner

from agentcomm.cli import app
from agentcomm.methods import make_method
from agentcomm.record import schemas as S
from agentcomm.record.trace import EmulatedClock, run_episodes
from agentcomm.record.writer import Recorder
from agentcomm.settings import ChannelSettings as C
from agentcomm.tasks import make_task

pytest.importorskip("foxglove", reason="the live view needs foxglove-sdk: pip install -e '.[live]'")
websockets = pytest.importorskip("websockets", reason="the test client needs websockets")

#: The protocol's subprotocol names: the classic one and the SDK's current one.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
TIMEOUT = 30.0


def _episodes(rec: Recorder, first: int, n: int) -> None:
    run_episodes(make_task("nav"), make_method("full"), [C(loss=0.5)] * n,
                 range(42 + first, 42 + first + n), observer=rec,
                 episodes=range(first, first + n))


async def _client(port: int, subscribed: threading.Event, produce, out: dict) -> None:
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS,
                                  open_timeout=TIMEOUT) as ws:
        out["subprotocol"] = ws.subprotocol
        channels: dict[str, dict] = {}
        loop = asyncio.get_running_loop()
        deadline = loop.time() + TIMEOUT
        while S.TOPIC_SCENE not in channels:
            msg = await asyncio.wait_for(ws.recv(), deadline - loop.time())
            if isinstance(msg, str):
                op = json.loads(msg)
                out.setdefault("ops", []).append(op["op"])
                if op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
        out["channels"] = channels
        scene = channels[S.TOPIC_SCENE]
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 7, "channelId": scene["id"]}]}))
        await loop.run_in_executor(None, subscribed.wait, TIMEOUT)
        producer = loop.run_in_executor(None, produce)
        got = []
        while len(got) < 5:
            msg = await asyncio.wait_for(ws.recv(), deadline + TIMEOUT - loop.time())
            if isinstance(msg, bytes) and msg[0] == 1:  # message data
                sub = int.from_bytes(msg[1:5], "little")
                ns = int.from_bytes(msg[5:13], "little")
                got.append((sub, ns, json.loads(msg[13:])))
        await producer
        out["messages"] = got


def test_a_foxglove_client_subscribes_to_the_scene_and_receives_it(tmp_path):
    from agentcomm.record.live import LiveServer

    live = LiveServer(port=0)  # an ephemeral port on loopback
    clock = EmulatedClock()
    for i in range(4):
        clock.add(i, 50, 40.0)
    path = tmp_path / "live.mcap"
    rec = Recorder(path, clock=clock, live=live)
    try:
        _episodes(rec, 0, 1)  # the channels exist (advertised to new clients)
        out: dict = {}
        asyncio.run(asyncio.wait_for(_client(
            live.port, live.event(S.TOPIC_SCENE),
            lambda: _episodes(rec, 1, 2), out), 3 * TIMEOUT))
    finally:
        rec.close()
    assert out["subprotocol"] in SUBPROTOCOLS
    assert out["ops"][0] == "serverInfo"
    ch = out["channels"][S.TOPIC_SCENE]
    assert ch["encoding"] == "json" and ch["schemaName"] == "foxglove.SceneUpdate"
    assert json.loads(ch["schema"])["title"] == "foxglove.SceneUpdate"
    assert {S.TOPIC_TX, S.TOPIC_RX, S.TOPIC_TRUTH} <= set(out["channels"])
    subs = {m[0] for m in out["messages"]}
    assert subs == {7}
    for _, ns, upd in out["messages"]:
        ids = {e["id"] for e in upd["entities"]}
        assert {"grid", "links", "agent0"} <= ids
        assert ns >= clock.slots[1][0]  # the episodes run after subscribing
    # the recording is complete as ever
    from agentcomm.record.reader import Recording
    assert len(Recording.load(path).episodes) == 3


def test_live_needs_the_recorder(tmp_path):
    res = CliRunner().invoke(app, ["up", "--live", "--no-record"])
    assert res.exit_code == 2 and "--live serves what the proxy records" in res.output
    res = CliRunner().invoke(app, ["up", "--live", "--live-port", "70000", "--record",
                                   str(tmp_path / "x.mcap")])
    assert res.exit_code == 2 and "0 to 65535" in res.output
    res = CliRunner().invoke(app, ["up", "--live-port", "9000"])
    assert res.exit_code == 2 and "add --live" in res.output
