#!/usr/bin/env python3
"""A client of ude2-serve in Python's standard library only (docs/serve.md): a job, then its files; or a live stream.

    python3 scripts/serve_client.py URL --text "a person waves" [--seconds 4] --out DIR   a text job's files into DIR
    python3 scripts/serve_client.py URL --audio F.wav --out DIR                          a speech job from F.wav
    python3 scripts/serve_client.py URL --stream F.wav [--json FRAMES.json]              F.wav (16 kHz mono PCM16)
                                                                                          over /v1/stream
    options: --checkpoint NAME, --token T (or $UDE2_SERVE_TOKEN), --formats bvh,glb
Prints one line per file or a summary of the stream; exit 1 with the server's error line otherwise.
"""
import argparse, base64, json, os, socket, struct, sys, time, urllib.error, urllib.parse, urllib.request, wave


def call(url, token, method="GET", body=None):
    req = urllib.request.Request(url, data=body, method=method, headers={"Content-Type": "application/json"})
    if token:
        req.add_header("Authorization", "Bearer " + token)
    try:
        with urllib.request.urlopen(req) as r:
            return r.read()
    except urllib.error.HTTPError as e:
        sys.exit("error: %s %s: %s" % (method, url, json.loads(e.read()).get("error")))


def job(a):
    request = {"formats": a.formats.split(","), "seed": 1}
    if a.checkpoint:
        request["checkpoint"] = a.checkpoint
    if a.text:
        request.update(text=a.text, seconds=a.seconds)
    else:
        request.update(modality="speech", audio_base64=base64.b64encode(open(a.audio, "rb").read()).decode())
    status = json.loads(call(a.url + "/v1/generate", a.token, "POST", json.dumps(request).encode()))
    while status["status"] in ("queued", "running"):
        time.sleep(0.2)
        status = json.loads(call(a.url + "/v1/jobs/" + status["id"], a.token))
    if status["status"] != "done":
        sys.exit("error: job %s %s: %s" % (status["id"], status["status"], status.get("error", "")))
    os.makedirs(a.out, exist_ok=True)
    for f in status["files"]:
        path = os.path.join(a.out, f["name"])
        with open(path, "wb") as out:
            out.write(call(a.url + f["url"], a.token))
        print("%s: %s, %d frames, %d bytes" % (path, f["format"], f["frames"], f["bytes"]))


# ---- WebSocket (RFC 6455), just what the stream needs: client frames are masked, the server's are not.
def ws_send(sock, opcode, payload):
    n = len(payload)
    head = bytes([0x80 | opcode]) + (bytes([0x80 | n]) if n < 126 else
                                     bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                                     bytes([0x80 | 127]) + struct.pack(">Q", n))
    mask = os.urandom(4)
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def ws_recv(f):
    """(opcode, payload) of the next whole message; (8, b'') once closed."""
    data, first = b"", None
    while True:
        h = f.read(2)
        if len(h) < 2:
            return 8, b""
        n = h[1] & 0x7F
        n = struct.unpack(">H", f.read(2))[0] if n == 126 else struct.unpack(">Q", f.read(8))[0] if n == 127 else n
        data += f.read(n)
        first = first if first is not None else h[0] & 0x0F
        if h[0] & 0x80:
            return first, data


def stream(a):
    u = urllib.parse.urlparse(a.url)
    sock = socket.create_connection((u.hostname, u.port or 80))
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    auth = "Authorization: Bearer %s\r\n" % a.token if a.token else ""
    sock.sendall(("GET /v1/stream HTTP/1.1\r\nHost: %s\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  "Sec-WebSocket-Key: %s\r\nSec-WebSocket-Version: 13\r\n%s\r\n"
                  % (u.netloc, base64.b64encode(os.urandom(16)).decode(), auth)).encode())
    f = sock.makefile("rb")
    status = f.readline().decode()
    while f.readline() not in (b"\r\n", b""):
        pass
    if " 101 " not in status:
        sys.exit("error: /v1/stream: " + status.strip())
    start = {"type": "start", "modality": "speech", "seed": 1}
    if a.checkpoint:
        start["checkpoint"] = a.checkpoint
    ws_send(sock, 1, json.dumps(start).encode())
    skeleton = json.loads(ws_recv(f)[1])
    if skeleton["type"] != "skeleton":
        sys.exit("error: /v1/stream: " + skeleton.get("error", ""))
    joints = len(skeleton["joints"])
    w = wave.open(a.stream)
    if (w.getframerate(), w.getnchannels(), w.getsampwidth()) != (16000, 1, 2):
        sys.exit("error: %s: expected 16 kHz mono 16-bit PCM" % a.stream)
    pcm = w.readframes(w.getnframes())
    for at in range(0, len(pcm), 3200):  # 100 ms per message, as fast as the socket takes it
        ws_send(sock, 2, pcm[at:at + 3200])
    ws_send(sock, 1, b'{"type": "end"}')
    frames = []
    while True:
        op, data = ws_recv(f)
        if op == 2:  # u32 index, f32 root x y z (metres), then f32 x y z w per joint
            index, = struct.unpack_from("<I", data)
            values = struct.unpack_from("<%df" % (3 + 4 * joints), data, 4)
            frames.append({"index": index, "root": values[:3], "quaternions": values[3:]})
        elif op == 1 and json.loads(data)["type"] == "end":
            end = json.loads(data)
        elif op == 1 and json.loads(data)["type"] == "error":
            sys.exit("error: /v1/stream: " + json.loads(data)["error"])
        elif op == 8:
            break
    print("stream: %d joints, %d frames in %d windows, latency median %.0f ms, p95 %.0f ms" % (
        joints, len(frames), end["windows"], end["latency_ms"]["median"], end["latency_ms"]["p95"]))
    if a.json:
        json.dump({"skeleton": skeleton, "frames": frames}, open(a.json, "w"))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("url")
    p.add_argument("--text")
    p.add_argument("--audio")
    p.add_argument("--stream")
    p.add_argument("--seconds", type=float, default=0)
    p.add_argument("--out", default=".")
    p.add_argument("--json")
    p.add_argument("--checkpoint", default="")
    p.add_argument("--formats", default="bvh,glb")
    p.add_argument("--token", default=os.environ.get("UDE2_SERVE_TOKEN", ""))
    a = p.parse_args()
    a.url = a.url.rstrip("/")
    stream(a) if a.stream else job(a)


if __name__ == "__main__":
    main()
