#!/usr/bin/env python3
"""An independent client of the live view, written against Foxglove's published
WebSocket protocol (github.com/foxglove/ws-protocol, docs/spec.md), not against the
server's code: it offers the protocol's subprotocols, reads serverInfo and the
advertised channels, subscribes, and decodes Message Data frames (opcode 0x01: a u32
subscription id, a u64 timestamp, the payload). Protobuf payloads are decoded with the
schema the server advertised (a base64 FileDescriptorSet), JSON ones as JSON.

Modes (one client each; the tests start several at once):
  decode  URL N OUT    subscribe to every channel, decode until N status messages, and
                       write every decoded message to OUT (JSON lines)
  stall   URL K OUT    subscribe, read nothing until frame K is published, then read to the
                       end: writes the status `published` counts received (their gaps
                       are its losses)
  drain   URL N        subscribe to every channel and receive until N status messages,
                       decoding only those (the benchmark's light viewer)
  silent  URL          subscribe to every channel and never read again, until killed
  hangup  URL          subscribe, read one message, and drop the TCP connection mid-stream
  garbage URL          send malformed and oversized messages, then check the server answers
"""
import base64
import json
import socket
import struct
import sys
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import connect

# The published spec's subprotocol, and the one Foxglove's SDK servers speak.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01


def open_connection(url, receive_buffer=None):
    """A connection; `receive_buffer` (bytes) shrinks the socket's receive buffer, so that
    a client that stops reading holds up the server's sends within a few frames."""
    sock = None
    if receive_buffer:
        host, port = url.split("//")[1].rsplit(":", 1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
        sock.connect((host, int(port)))
    ws = connect(url, sock=sock, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=20)
    assert ws.subprotocol in SUBPROTOCOLS, ws.subprotocol
    return ws


def handshake(ws, timeout=20):
    """serverInfo, then advertise messages until every expected topic is known."""
    info, channels = None, {}
    deadline = time.time() + timeout
    while time.time() < deadline and (info is None or len(channels) < 4):
        msg = ws.recv(timeout=max(0.1, deadline - time.time()))
        if isinstance(msg, bytes):
            continue
        m = json.loads(msg)
        if m["op"] == "serverInfo":
            info = m
        elif m["op"] == "advertise":
            for c in m["channels"]:
                channels[c["id"]] = c
    assert info is not None, "no serverInfo"
    return info, channels


def subscribe_all(ws, channels):
    """Every channel, the status last (the server waits for that one's viewers)."""
    subs = {}
    ordered = sorted(channels.values(), key=lambda c: (c["topic"].endswith("/status"), c["id"]))
    for i, c in enumerate(ordered):
        subs[i + 1] = c
    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c["id"]} for s, c in subs.items()]}))
    return subs


def decoder(channel):
    """A function from payload bytes to a JSON-able value, from the channel's advertisement."""
    if channel["encoding"] == "json":
        return lambda b: json.loads(b)
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf", channel
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))

    def decode(b):
        m = cls.FromString(b)
        if channel["schemaName"] == "foxglove.PointCloud":
            return point_cloud(m)
        if channel["schemaName"] == "foxglove.SceneUpdate":
            return {e.id: {"cubes": [[c.size.x, c.size.y, c.size.z] for c in e.cubes], "arrows": [a.shaft_length for a in e.arrows]}
                    for e in m.entities}
        return {}

    return decode


# PackedElementField numeric types (foxglove.PackedElementField.NumericType).
NUMERIC = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i", 7: "<f", 8: "<d"}


def point_cloud(m):
    """Every point's fields by name, read at their offsets."""
    fields = [(f.name, f.offset, NUMERIC[f.type]) for f in m.fields]
    n = len(m.data) // m.point_stride
    points = []
    for i in range(n):
        base = i * m.point_stride
        points.append({name: struct.unpack_from(fmt, m.data, base + off)[0] for name, off, fmt in fields})
    return {"frame_id": m.frame_id, "stamp": m.timestamp.seconds + m.timestamp.nanos * 1e-9 if hasattr(m.timestamp, "seconds") else None,
            "points": points}


def data_frames(ws, subs, decoders, until, timeout):
    """Yields (topic, decoded) for each Message Data frame until `until()` or the timeout."""
    deadline = time.time() + timeout
    while not until() and time.time() < deadline:
        try:
            msg = ws.recv(timeout=max(0.1, deadline - time.time()))
        except TimeoutError:
            break
        if not isinstance(msg, bytes) or msg[0] != MESSAGE_DATA:
            continue
        sub, _ts = struct.unpack_from("<IQ", msg, 1)
        c = subs[sub]
        yield c["topic"], decoders[sub](msg[13:])


def decode_mode(url, n, out):
    ws = open_connection(url)
    info, channels = handshake(ws)
    subs = subscribe_all(ws, channels)
    decoders = {s: decoder(c) for s, c in subs.items()}
    statuses = []
    with open(out, "w") as f:
        f.write(json.dumps({"serverInfo": info, "channels": {c["topic"]: c["schemaName"] for c in channels.values()}}) + "\n")
        for topic, value in data_frames(ws, subs, decoders, lambda: len(statuses) >= n, 120):
            if topic.endswith("/status"):
                statuses.append(value)
            f.write(json.dumps({"topic": topic, "value": value}) + "\n")
    ws.close()
    assert len(statuses) >= n, f"{len(statuses)} status messages of {n}"


def drain_mode(url, n):
    """Subscribes to every channel and receives every message until N status messages,
    decoding only the statuses: a viewer that costs the machine little, for the benchmark."""
    ws = open_connection(url)
    _, channels = handshake(ws)
    subs = subscribe_all(ws, channels)
    statuses, received = 0, 0
    while statuses < n:
        msg = ws.recv(timeout=120)
        if isinstance(msg, bytes) and msg[0] == MESSAGE_DATA:
            received += 1
            sub, _ = struct.unpack_from("<IQ", msg, 1)
            statuses += subs[sub]["topic"].endswith("/status")
    ws.close()
    print(f"drain: {received} messages, {statuses} statuses")


def silent_mode(url):
    """Subscribes to every channel and never reads again, until killed."""
    ws = open_connection(url, receive_buffer=4096)
    _, channels = handshake(ws)
    subscribe_all(ws, channels)
    time.sleep(3600)


def stall_mode(url, resume_at, out):
    """Subscribes and reads nothing until a second connection sees frame `resume_at`
    published, then reads until 100 frames past it (or the server closes): what it lost
    shows as the gaps in the `published` counts it did receive."""
    ws = open_connection(url, receive_buffer=4096)
    _, channels = handshake(ws)
    subs = subscribe_all(ws, channels)
    watch = open_connection(url)
    _, watch_channels = handshake(watch)
    watch_subs = subscribe_all(watch, {i: c for i, c in watch_channels.items() if c["topic"].endswith("/status")})
    seen = [0]
    for _, value in data_frames(watch, watch_subs, {1: json.loads}, lambda: seen[0] >= resume_at, 120):
        seen[0] = value["published"]
    watch.close()
    published = []
    deadline = time.time() + 60
    while time.time() < deadline and not (published and published[-1] >= seen[0] + 100):
        try:
            msg = ws.recv(timeout=10)
        except Exception:  # closed by the server at its end, or nothing more
            break
        if isinstance(msg, bytes) and msg[0] == MESSAGE_DATA:
            sub, _ = struct.unpack_from("<IQ", msg, 1)
            if subs[sub]["topic"].endswith("/status"):
                published.append(json.loads(msg[13:])["published"])
    with open(out, "w") as f:
        json.dump({"resumed_at": seen[0], "published": published}, f)


def hangup_mode(url):
    ws = open_connection(url)
    _, channels = handshake(ws)
    subscribe_all(ws, channels)
    ws.recv(timeout=30)
    # No close frame: the TCP connection just goes, as a client that crashes.
    ws.socket.shutdown(socket.SHUT_RDWR)
    ws.socket.close()


def garbage_mode(url):
    for junk in ["not json", "{\"op\": \"subscribe\", \"subscriptions\": \"x\"}", "{\"op\": \"no such op\"}",
                 b"\xff\x00\x01garbage", "{" * 100000, b"\x01" * (4 << 20)]:
        try:
            ws = open_connection(url)
            handshake(ws)
            ws.send(junk)
            # The server may answer with a status message or close this connection;
            # either is fine, as long as the others are untouched.
            try:
                ws.recv(timeout=1)
            except Exception:
                pass
            ws.close()
        except Exception as e:  # a refused or closed connection is an answer too
            print(f"garbage {str(junk)[:20]!r}: {type(e).__name__}", file=sys.stderr)
    # And the server still answers a well-behaved client.
    ws = open_connection(url)
    info, channels = handshake(ws)
    assert len(channels) == 4, channels
    ws.close()


if __name__ == "__main__":
    mode, url = sys.argv[1], sys.argv[2]
    if mode == "decode":
        decode_mode(url, int(sys.argv[3]), sys.argv[4])
    elif mode == "drain":
        drain_mode(url, int(sys.argv[3]))
    elif mode == "silent":
        silent_mode(url)
    elif mode == "stall":
        stall_mode(url, int(sys.argv[3]), sys.argv[4])
    elif mode == "hangup":
        hangup_mode(url)
    elif mode == "garbage":
        garbage_mode(url)
    else:
        sys.exit(f"unknown mode {mode}")
