"""Live in Foxglove: `--foxglove` serves the MCAP files' channels over Foxglove's
WebSocket protocol. A client written here from the protocol's text (the `websockets`
package, subprotocol ``foxglove.sdk.v1``: a JSON ``advertise`` of the channels, a JSON
``subscribe``, binary message frames of opcode 1, subscription id, log time, payload)
subscribes to everything and decodes each payload with mcap_ros2's CDR decoder (an
implementation independent of the encoder) against the run file the same command wrote."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess

import numpy as np
import pytest
import websockets                                   # (the test extra's: pyproject.toml)

from conftest import WMRTRACK
from wmrtrack.analysis.runio import read_run


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _client(url: str, until_closed: bool = True, timeout: float = 60.0, gap: float = 0.0):
    """Connect (retrying while the server starts), subscribe to every channel advertised
    (all of an advertisement in one message, or with ``gap`` one message a channel, gap
    seconds apart, as a slow client would), collect (channel, log time, payload) until
    the server closes the connection."""
    for _ in range(200):
        try:
            ws = await websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None)
            break
        except OSError:
            await asyncio.sleep(0.05)
    else:
        raise AssertionError(f"no server at {url}")
    channels: dict[int, dict] = {}
    got: list[tuple[dict, int, bytes]] = []
    subs: dict[int, int] = {}
    info = None
    async with ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        try:
            async with asyncio.timeout(timeout):
                async for frame in ws:
                    if isinstance(frame, str):
                        msg = json.loads(frame)
                        if msg["op"] == "serverInfo":
                            info = msg
                        elif msg["op"] == "advertise":
                            new = [c for c in msg["channels"] if c["id"] not in channels]
                            for c in new:
                                channels[c["id"]] = c
                                subs[len(subs) + 1] = c["id"]
                            wanted = [{"id": sid, "channelId": cid} for sid, cid in subs.items()
                                      if cid in {c["id"] for c in new}]
                            for part in ([w] for w in wanted) if gap else [wanted]:
                                await ws.send(json.dumps({"op": "subscribe", "subscriptions": part}))
                                await asyncio.sleep(gap)
                    else:
                        opcode, sid, t = struct.unpack_from("<BIQ", frame)
                        assert opcode == 1
                        got.append((channels[subs[sid]], t, bytes(frame[13:])))
        except websockets.ConnectionClosed:
            pass
    return info, channels, got


def _served(argv: list[str], port: int, timeout: float = 60.0, gap: float = 0.0):
    """`wmrtrack ARGV` serving Foxglove at ``port``, with this file's client attached until
    it ends: (its stderr, serverInfo, the channels advertised, the messages received)."""
    proc = subprocess.Popen([str(WMRTRACK), *argv, "--foxglove", f"127.0.0.1:{port}"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        info, channels, got = asyncio.run(_client(f"ws://127.0.0.1:{port}", gap=gap))
        _, stderr = proc.communicate(timeout=timeout)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    return stderr, info, channels, got


def _decode(channel: dict, payload: bytes):
    from mcap_ros2.decoder import DecoderFactory

    class Schema:
        id, name, encoding, data = 1, channel["schemaName"], channel["schemaEncoding"], channel["schema"].encode()
    return DecoderFactory().decoder_for("cdr", Schema)(payload)


def test_a_client_subscribing_channel_by_channel_misses_no_step():
    """A client that subscribes to one channel at a time, 0.1 s apart: the run starts once
    its subscriptions have settled, so every topic gets every step (a run that started at
    the first subscription lost the first steps of the channels subscribed after it)."""
    port = _free_port()
    stderr, _, channels, got = _served(["sim", "--scenario", "paper", "--duration", "0.5", "--model", "c",
                                        "--quiet"], port, gap=0.1)
    counts: dict[str, int] = {}
    for c, _, _ in got:
        counts[c["topic"]] = counts.get(c["topic"], 0) + 1
    assert len(channels) >= 5 and counts == {c["topic"]: 50 for c in channels.values()}, counts


def test_sim_serves_the_mcap_channels_to_a_foxglove_client_and_its_messages_are_the_run_file(tmp_path):
    port = _free_port()
    out = tmp_path / "run.npz"
    mcap = tmp_path / "run.mcap"
    stderr, info, channels, got = _served(["sim", "--scenario", "paper", "--duration", "1", "--model", "c",
                                           "--out", str(out), "--quiet"], port)
    assert f"serving Foxglove at ws://127.0.0.1:{port}" in stderr and "streamed 100 steps to Foxglove" in stderr
    assert info["name"] == "wmrtrack"
    # the channels, schemas and encodings of the MCAP file the same run writes
    subprocess.run([str(WMRTRACK), "sim", "--scenario", "paper", "--duration", "1", "--model", "c", "--out",
                    str(mcap), "--quiet"], check=True, capture_output=True)
    from mcap.reader import make_reader
    with open(mcap, "rb") as fh:
        summary = make_reader(fh).get_summary()
    in_file = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].data.decode(),
                         c.message_encoding) for c in summary.channels.values()}
    served = {c["topic"]: (c["schemaName"], c["schema"], c["encoding"]) for c in channels.values()}
    assert served == in_file
    assert {c["schemaEncoding"] for c in channels.values()} == {"ros2msg"}
    cols = read_run(out)
    by_topic: dict[str, list] = {}
    for c, t, payload in got:
        by_topic.setdefault(c["topic"], []).append((t, _decode(c, payload)))
    n = len(cols["k"])
    assert {t: len(v) for t, v in by_topic.items()} == {t: n for t in in_file}       # every step, every topic
    odom = by_topic["/odom"]
    assert [m.pose.pose.position.x for _, m in odom] == list(cols["x"])
    assert [m.twist.twist.angular.z for _, m in odom] == list(cols["omega"])
    steps = [m for _, m in by_topic["/wmrtrack/step"]]
    assert [s.k for s in steps] == list(cols["k"]) and [s.duty_l for s in steps] == list(cols["dutyL"])
    tf = [m.transforms[0] for _, m in by_topic["/tf"]]
    assert all(tr.child_frame_id == "base_link" for tr in tf) and tf[-1].transform.translation.y == cols["y"][-1]
    # stamped from the moment the run started, Ts apart
    stamps = np.array([t for t, _ in odom], np.int64)
    assert np.all(np.diff(stamps) == 10_000_000)


def test_a_board_s_frames_are_served_by_type_with_the_pose_of_its_step_results(tmp_path):
    """`run --foxglove` against the host board: its frames on /board/<type>, decoded
    equal to the capture the same run recorded, and /estimate from its STEP_RESULTs."""
    from wmrtrack.boards.capture import message_columns, read_capture
    from conftest import virtual_board
    port = _free_port()
    cap = tmp_path / "run.cap"
    with virtual_board() as (board_port, _):
        # 3 s (300 steps): the client's subscription, late by up to a second or two on a
        # loaded machine, still sees more than 50 of them
        _, info, channels, got = _served(["run", "--port", f"socket://127.0.0.1:{board_port}", "--scenario", "paper",
                                          "--duration", "3", "--input", "frames", "--capture", str(cap)], port)
    results = [(t, _decode(c, p)) for c, t, p in got if c["topic"] == "/board/step_result"]
    sr = message_columns(read_capture(cap), "STEP_RESULT")
    board = sr["origin"] == "board"
    # the client subscribes a moment after the first frames: what it got is the capture's tail, exactly
    k = [m.k for _, m in results]
    assert len(k) > 50 and k == list(sr["k"][board][-len(k):])
    assert [m.meas_x for _, m in results] == [float(v) for v in sr["meas_x"][board][-len(k):]]
    # /estimate of each STEP_RESULT, stamped with it (each channel's subscription starts on its own)
    est = {t: _decode(c, p) for c, t, p in got if c["topic"] == "/estimate"}
    both = [(est[t], m) for t, m in results if t in est]
    assert len(both) > 50 and all(e.pose.pose.position.x == m.meas_x for e, m in both)
    assert "/odom" not in {c["topic"] for c in channels.values()}          # no true pose on a link


def test_the_foxglove_layout_shipped_plots_fields_the_channels_have(tmp_path):
    """docs/foxglove-layout.json: every panel in the layout's tree has its config, and
    every message path it plots names a topic the run's channels serve and a field its
    schema defines (a renamed column would leave a plot silently empty)."""
    from pathlib import Path

    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json").read_text())

    def panels(node):
        if isinstance(node, str):
            return [node]
        return panels(node["first"]) + panels(node["second"])
    assert sorted(panels(layout["layout"])) == sorted(layout["configById"])
    run = tmp_path / "run.mcap"
    subprocess.run([str(WMRTRACK), "sim", "--scenario", "field", "--duration", "0.2", "--model", "c", "--out",
                    str(run), "--quiet"], check=True, capture_output=True)
    decoded = {}
    from wmrtrack.analysis.mcap_log import read_messages
    for topic, _, _, m in read_messages(run):
        decoded.setdefault(topic, m)
    paths = [p["value"] for c in layout["configById"].values() for p in c.get("paths", [])]
    assert len(paths) >= 10
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in decoded, path
        value = decoded[topic]
        for f in fields.split("."):
            assert hasattr(value, f), path
            value = getattr(value, f)
        assert isinstance(value, (int, float)), path
    for topic in layout["configById"]["3D!wmrtrack"]["topics"]:
        assert topic in decoded


@pytest.mark.hil
def test_hil_serves_its_runs_channels_the_true_pose_beside_the_images_outputs(firmware_image, tmp_path):
    """`hil --foxglove`: the run file's channels as `sim` serves them (the true pose on
    /odom and /tf, the image's outputs on /wmrtrack/step), and the image's frames by type;
    each step's message equal to the row of the run file the same command wrote."""
    port = _free_port()
    out = tmp_path / "hil.npz"
    _, _, channels, got = _served(["hil", "--scenario", "field", "--duration", "1", "--image", str(firmware_image),
                                   "--out", str(out), "--quiet"], port, timeout=120)
    topics = {c["topic"] for c in channels.values()}
    assert {"/odom", "/tf", "/estimate", "/cmd_vel", "/wmrtrack/step", "/board/step_result"} <= topics
    cols = read_run(out)
    steps = {m.k: m for m in (_decode(c, p) for c, _, p in got if c["topic"] == "/wmrtrack/step")}
    odom = [_decode(c, p) for c, _, p in got if c["topic"] == "/odom"]
    assert len(steps) == len(odom) == len(cols["k"])          # the run waited for the client: every step
    for k, m in steps.items():
        assert (m.x, m.duty_l, m.mode) == (cols["x"][k], cols["dutyL"][k], cols["mode"][k])
