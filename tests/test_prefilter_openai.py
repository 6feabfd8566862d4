"""The openai prefilter backend against a real HTTP server on 127.0.0.1 that speaks the chat-completions
protocol: it checks what the client sends and answers good, malformed and failing replies."""

from __future__ import annotations

import base64
import contextlib
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import cv2
import numpy as np
import pytest
from runner_helpers import make_image_folder

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.driver import Driver
from manifests.parquet_io import read_latest
from stages.prefilter.openai_backend import EndpointError, OpenAIBackend
from stages.prefilter.prompt import PROMPT, InvalidAnswer
from stages.prefilter.stage import RAW_ANSWER_FILE, Config

GOOD = {"classification": "REJECT_SOFT", "reason": "rotation only", "scene_dynamics": "Static"}


class FakeVLM:
    """A chat-completions server. ``script`` is a list of replies: a dict (the message content as JSON),
    a str (raw content), an int (HTTP status with an error body) or "sleep" (answers too late)."""

    def __init__(self) -> None:
        self.script: list = []
        self.requests: list[dict] = []
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep test output quiet
                pass

            def do_POST(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                owner.requests.append({"path": self.path, "auth": self.headers.get("Authorization"), "body": body})
                step = owner.script.pop(0) if owner.script else GOOD
                if step == "sleep":
                    time.sleep(1.0)
                    step = GOOD
                if isinstance(step, int):
                    self.send_response(step)
                    self.end_headers()
                    self.wfile.write(b'{"error": "boom"}')
                    return
                content = json.dumps(step) if isinstance(step, dict) else step
                reply = {
                    "id": "x",
                    "object": "chat.completion",
                    "choices": [{"index": 0, "message": {"role": "assistant", "content": content}}],
                }
                data = json.dumps(reply).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                with contextlib.suppress(BrokenPipeError):
                    self.wfile.write(data)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()
        self.base_url = f"http://127.0.0.1:{self.server.server_address[1]}/v1"

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture()
def vlm():
    server = FakeVLM()
    yield server
    server.close()


def _backend(vlm: FakeVLM, **kw) -> OpenAIBackend:
    cfg = Config(backend="openai", base_url=vlm.base_url, model="qwen2.5-vl-7b", api_key_env="PF_TEST_KEY", **kw)
    return OpenAIBackend.from_config(cfg)


def _frames(n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, (60, 80, 3), dtype=np.uint8) for _ in range(n)]


def test_request_carries_model_verbatim_prompt_images_and_key(vlm, monkeypatch):
    monkeypatch.setenv("PF_TEST_KEY", "sk-test-123")
    verdict, meta = _backend(vlm).classify(_frames(5))
    assert (verdict.classification, verdict.reason, verdict.scene_dynamics) == (
        "REJECT_SOFT",
        "rotation only",
        "Static",
    )
    assert meta == {"attempts": 1}
    (req,) = vlm.requests
    assert req["path"] == "/v1/chat/completions" and req["auth"] == "Bearer sk-test-123"
    body = req["body"]
    assert body["model"] == "qwen2.5-vl-7b" and body["response_format"] == {"type": "json_object"}
    (msg,) = body["messages"]
    parts = msg["content"]
    assert parts[0] == {"type": "text", "text": PROMPT}
    images = [p for p in parts if p["type"] == "image_url"]
    assert len(images) == 5
    url = images[0]["image_url"]["url"]
    assert url.startswith("data:image/jpeg;base64,")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (60, 80, 3)


def test_prompt_is_the_papers_text():
    tex = Path(__file__).resolve().parents[2] / "shared/reference/vggt_omega_paper.tex"
    if not tex.exists():
        pytest.skip("paper source not found")
    assert PROMPT.count("\n") > 30
    for line in (
        '"You are an expert in computer vision, photogrammetry, and Multi-View Geometry (MVG)."',
        "5. Dynamic Dominance: Is the frame dominated (>90%) by a moving subject (e.g., a close-up talking head) "
        "while the static background is visible but minimal?",
        "5. Non-Pinhole Projections: Is the footage 360° equirectangular or heavily distorted fisheye without calibration?",
        "ACCEPT: High-quality candidate. Single shot, clear translation/parallax, good texture, rigid geometry.",
    ):
        assert line in PROMPT
    text = tex.read_text()
    for frag in ("Must be a single continuous shot", "Translation is required for depth", "only the camera is moving"):
        assert frag in text and frag in PROMPT


def test_no_key_sends_no_auth_header(vlm, monkeypatch):
    monkeypatch.delenv("PF_TEST_KEY", raising=False)
    _backend(vlm).classify(_frames(1))
    assert vlm.requests[0]["auth"] is None


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ("Sure! The clip looks great.", "not JSON"),
        ('{"classification": "MAYBE", "reason": "x", "scene_dynamics": "Static"}', "is not one of"),
        ('{"classification": "ACCEPT", "reason": "x"}', "lacks key"),
        ('["ACCEPT"]', "not an object"),
        ('{"classification": "ACCEPT", "reason": "x", "scene_dynamics": "Moving"}', "scene_dynamics"),
    ],
)
def test_malformed_answers_raise_with_raw_text(vlm, content, problem):
    vlm.script = [content]
    with pytest.raises(InvalidAnswer) as info:
        _backend(vlm).classify(_frames(2))
    assert info.value.raw == content and problem in str(info.value)
    assert len(vlm.requests) == 1  # an answer is not retried


def test_fenced_json_is_accepted(vlm):
    vlm.script = ["```json\n" + json.dumps(GOOD) + "\n```"]
    assert _backend(vlm).classify(_frames(1))[0].classification == "REJECT_SOFT"


def test_5xx_then_success_is_retried_with_backoff(vlm):
    vlm.script = [500, 503, GOOD]
    t0 = time.perf_counter()
    verdict, meta = _backend(vlm, backoff_s=0.1, max_retries=3).classify(_frames(1))
    assert meta["attempts"] == 3 and verdict.classification == "REJECT_SOFT"
    assert time.perf_counter() - t0 >= 0.1 + 0.2 - 0.02  # 0.1 s then 0.2 s back-off


def test_timeout_is_retried_then_gives_up(vlm):
    vlm.script = ["sleep", GOOD]
    _verdict, meta = _backend(vlm, timeout_s=0.3, backoff_s=0.05, max_retries=1).classify(_frames(1))
    assert meta["attempts"] == 2
    vlm.script = ["sleep", "sleep"]
    with pytest.raises(EndpointError, match="failed after 2 attempts: timed out"):
        _backend(vlm, timeout_s=0.3, backoff_s=0.05, max_retries=1).classify(_frames(1))


def test_4xx_is_not_retried_and_connection_refused_is(vlm):
    vlm.script = [400]
    with pytest.raises(EndpointError, match="HTTP 400"):
        _backend(vlm, backoff_s=0.01).classify(_frames(1))
    assert len(vlm.requests) == 1
    dead = Config(backend="openai", base_url="http://127.0.0.1:9/v1", model="m", max_retries=1, backoff_s=0.01)
    with pytest.raises(EndpointError, match="connection failed"):
        OpenAIBackend.from_config(dead).classify(_frames(1))


def test_stage_through_the_runner(vlm, tmp_path, monkeypatch):
    monkeypatch.setenv("PF_TEST_KEY", "sk-secret-value")
    folders = [make_image_folder(tmp_path / f"clip{i}", n=6, seed=i) for i in range(3)]
    lst = tmp_path / "l.txt"
    lst.write_text("".join(f"{f}\n" for f in folders))
    vlm.script = [dict(GOOD, classification="ACCEPT"), GOOD, "not json at all " * 40]
    cfg = {"backend": "openai", "base_url": vlm.base_url, "model": "m", "api_key_env": "PF_TEST_KEY", "n_frames": 4}
    pipeline = configured_pipeline(RunConfig(stages={"prefilter": cfg}))
    Driver(pipeline, select("ingest,prefilter", pipeline), tmp_path / "w", make_executor("local", 0)).run(
        parse_list(lst)
    )
    rows = sorted(read_latest(tmp_path / "w", "prefilter").to_pylist(), key=lambda r: r["source"])
    assert [r["status"] for r in rows] == ["ok", "rejected", "failed"]
    assert rows[0]["classification"] == "ACCEPT" and rows[0]["n_frames_sent"] == 4 and rows[0]["backend"] == "openai"
    assert rows[1]["classification"] == "REJECT_SOFT" and rows[1]["reason"].startswith("REJECT_SOFT")
    assert rows[2]["error_type"] == "InvalidAnswer" and "not JSON" in rows[2]["error"]
    codes = [r["reason_code"] for r in rows]
    assert codes == ["prefilter.accept", "prefilter.vlm_reject_soft", "prefilter.invalid_answer"]
    assert len(rows[2]["error"]) < 600  # raw text truncated in the message ...
    raw = (tmp_path / "w" / "clips" / rows[2]["clip_id"] / "logs" / RAW_ANSWER_FILE).read_text()
    assert raw == "not json at all " * 40  # ... and kept whole
    assert all(
        len([p for p in r["body"]["messages"][0]["content"] if p["type"] == "image_url"]) == 4 for r in vlm.requests
    )
    for f in (tmp_path / "w").rglob("*"):
        if f.is_file() and f.suffix in (".txt", ".json"):
            assert "sk-secret-value" not in f.read_text(errors="replace")
