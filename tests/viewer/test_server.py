"""The viewer's HTTP interface: answers, loopback by default, no file outside two folders, 4xx."""

from __future__ import annotations

import http.client
import json
import os
import socket
from dataclasses import dataclass

import numpy as np
import pytest

from fluorotrack.cli.view import add_arguments
from fluorotrack.viewer.server import DEFAULT_HOST, RunningServer, is_loopback

pytestmark = pytest.mark.slow


@dataclass
class Answer:
    status_code: int
    headers: dict
    content: bytes

    @property
    def text(self) -> str:
        return self.content.decode("utf-8", errors="replace")

    def json(self):
        return json.loads(self.content)


class Client:
    """Raw HTTP on the server's socket: paths are sent exactly as written (no normalising)."""

    def __init__(self, port: int, host_header: str | None = None) -> None:
        self.port = port
        self.host_header = host_header

    def request(self, method: str, path: str, content: bytes | None = None,
                headers: dict | None = None) -> Answer:
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
        try:
            hdrs = dict(headers or {})
            if self.host_header is not None:
                hdrs["Host"] = self.host_header
            conn.request(method, path, body=content, headers=hdrs)
            resp = conn.getresponse()
            return Answer(resp.status, {k.lower(): v for k, v in resp.getheaders()}, resp.read())
        finally:
            conn.close()

    def get(self, path: str, headers: dict | None = None) -> Answer:
        return self.request("GET", path, headers=headers)

    def post(self, path: str, json: dict | None = None, content: bytes | None = None,
             headers: dict | None = None) -> Answer:
        if json is not None:
            content = __import__("json").dumps(json).encode()
            headers = {"Content-Type": "application/json", **(headers or {})}
        return self.request("POST", path, content=content, headers=headers)


@pytest.fixture
def server(session):
    with RunningServer(session) as srv:
        yield srv


@pytest.fixture
def client(server):
    return Client(server.port)


def test_meta_frames_views_and_series(client, session):
    meta = client.get("/api/meta").json()
    assert meta["n_frames"] == 6 and [c["name"] for c in meta["cameras"]] == ["cam1", "cam2"]
    assert [b["name"] for b in meta["bones"]] == ["T11", "T12", "L1", "L2"]
    jpeg = client.get("/api/frames/2/views/cam2")
    assert jpeg.status_code == 200 and jpeg.headers["content-type"] == "image/jpeg"
    assert jpeg.content[:2] == b"\xff\xd8"
    png = client.get("/api/frames/2/views/cam2?format=png")
    assert png.content[:8] == b"\x89PNG\r\n\x1a\n"
    import cv2

    image = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image.shape == (276, 336)
    state = client.get("/api/frames/3").json()
    assert state["bones"]["L1"]["status"] == "low-score"
    assert client.get("/api/series").json()["flagged"] == [3, 4]
    page = client.get("/")
    assert page.status_code == 200 and "viewer.js" in page.text
    assert client.get("/static/viewer.js").status_code == 200


def test_packed_contours_hold_the_same_segments_as_the_json(client, session):
    packed = client.get("/api/frames/1/contours")
    assert packed.headers["content-type"] == "application/octet-stream"
    state = client.get("/api/frames/1").json()
    assert "contours" not in client.get("/api/frames/1?contours=0").json()
    data, offset = packed.content, 0
    for cam in ("cam1", "cam2"):
        for bone in session.bones:
            n = int(np.frombuffer(data, "<u4", 1, offset)[0])
            values = np.frombuffer(data, "<f4", n, offset + 4)
            offset += 4 + 4 * n
            np.testing.assert_allclose(values, state["contours"][cam][bone], atol=0.006)
    assert offset == len(data)


def test_nudge_over_http_returns_the_moved_contour(client):
    before = client.get("/api/frames/0").json()["contours"]["cam1"]["L2"]
    after = client.post("/api/nudge", json={"frame": 0, "bone": "L2", "axis": "ry",
                                            "amount": 4.0}).json()
    assert after["bones"]["L2"]["status"] == "corrected"
    assert after["contours"]["cam1"]["L2"] != before


@pytest.mark.parametrize("path", [
    "/files/trial/../../../../etc/passwd",
    "/files/trial/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
    "/files/trial/..%2f..%2f..%2f..%2fetc%2fpasswd",
    "/files/result/%2fetc%2fpasswd",
    "/files/result//etc/passwd",
    "/files/other/etc/passwd",
    "/files/trial/images",  # a folder, not a file
    "/static/../server.py",
    "/static/%2e%2e/server.py",
])
def test_no_file_outside_the_trial_and_result_folders(client, path):
    response = client.get(path)
    assert response.status_code == 404, (path, response.text[:200])
    assert b"root:" not in response.content and b"import" not in response.content


def test_a_symbolic_link_out_of_the_result_folder_is_not_followed(client, session, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("secret")
    os.symlink(secret, session.result.folder / "link.txt")
    assert client.get("/files/result/link.txt").status_code == 404
    assert client.get("/files/result/poses.csv").text.startswith("frame,bone,m00")
    assert client.get("/files/trial/trial.toml").status_code == 200


@pytest.mark.parametrize("method, path, body, status", [
    ("post", "/api/nudge", b"{not json", 400),
    ("post", "/api/nudge", b"[1, 2]", 400),
    ("post", "/api/nudge", b'{"frame": "1", "bone": "L1", "axis": "tx", "amount": 1}', 400),
    ("post", "/api/nudge", b'{"frame": 1, "bone": "L1", "axis": "tw", "amount": 1}', 400),
    ("post", "/api/nudge", b'{"frame": 1, "bone": "L1", "axis": "tx", "amount": 1e9}', 400),
    ("post", "/api/nudge", b'{"frame": 1, "bone": "L1", "axis": "tx", "amount": NaN}', 400),
    ("post", "/api/nudge", b'{"frame": 1, "bone": "L1", "axis": "tx", "amount": true}', 400),
    ("post", "/api/nudge", b'{"frame": 99, "bone": "L1", "axis": "tx", "amount": 1}', 404),
    ("post", "/api/nudge", b'{"frame": 1, "bone": "femur", "axis": "tx", "amount": 1}', 404),
    ("post", "/api/track", b'{"frame": 1, "direction": "sideways"}', 400),
    ("post", "/api/register", b'{}', 400),
    ("post", "/api/picks", b'{"frame": 0, "bone": "L1", "landmark": "+x", "camera": "cam9",'
                           b' "u": 1, "v": 2}', 404),
    ("post", "/api/picks", b'{"frame": 0, "bone": "L1", "landmark": "nope", "camera": "cam1",'
                           b' "u": 1, "v": 2}', 404),
    ("get", "/api/frames/-1", None, 404),
    ("get", "/api/frames/x", None, 400),
    ("get", "/api/frames/0/views/cam9", None, 404),
    ("get", "/api/frames/0/views/cam1?format=bmp", None, 400),
    ("get", "/api/frames/0/landmarks/femur", None, 404),
    ("get", "/api/jobs/77", None, 404),
    ("get", "/api/jobs/abc", None, 404),
    ("get", "/api/nudge", None, 405),
    ("delete", "/api/picks", None, 405),
    ("get", "/no/such/page", None, 404),
])
def test_malformed_requests_get_4xx(client, method, path, body, status):
    kwargs = {} if body is None else {"content": body,
                                      "headers": {"content-type": "application/json"}}
    response = client.request(method.upper(), path, **kwargs)
    assert response.status_code == status, response.text[:300]


def test_bodies_must_be_small_json(client):
    r = client.post("/api/nudge", content=b"frame=1", headers={"content-type": "text/plain"})
    assert r.status_code == 415  # a plain form post from another site cannot act
    big = b'{"frame": 1, "pad": "' + b"x" * 70000 + b'"}'
    r = client.post("/api/register", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert client.get("/api/meta").status_code == 200  # still serving


def test_loopback_by_default_and_other_host_names_refused(session):
    """Bound to 127.0.0.1 unless --host says otherwise; a DNS-rebinding Host is refused."""
    parser = __import__("argparse").ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(["trial"]).host == DEFAULT_HOST == "127.0.0.1"
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    with RunningServer(session) as server:
        assert server.socket.getsockname()[0] == "127.0.0.1"
        assert Client(server.port).get("/api/meta").status_code == 200
        rebinding = Client(server.port, host_header="evil.example:80").get("/api/meta")
        assert rebinding.status_code == 400
        address = _non_loopback_address()
        if address is not None:  # the same port on a real interface answers nothing
            with pytest.raises(ConnectionRefusedError):
                socket.create_connection((address, server.port), timeout=3)


def _non_loopback_address() -> str | None:
    """An IPv4 address of this machine other than loopback, if it has one."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.254.254.254", 1))  # no packet is sent for UDP connect
            address = s.getsockname()[0]
        except OSError:
            return None
    return None if is_loopback(address) else address
