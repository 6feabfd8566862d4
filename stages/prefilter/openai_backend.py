"""The ``openai`` prefilter backend: any OpenAI-compatible chat-completions server serving a VLM
(vLLM, SGLang, Ollama, ...), through the standard library only (``urllib``).

One request per clip: the paper's prompt verbatim as a text part, then ``n_frames`` frames as base64
JPEG ``image_url`` parts, ``response_format`` json_object (``json_mode``). 5xx / 429 answers, timeouts
and connection errors are retried with exponential back-off (``max_retries``, ``backoff_s``); other 4xx
answers fail at once. The API key is read from the environment variable named by ``api_key_env`` and
is never logged. The reply is validated by :func:`stages.prefilter.prompt.parse_answer`.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import socket
import time
import urllib.error
import urllib.request
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from stages.base import StageError
from stages.prefilter.prompt import PROMPT, InvalidAnswer, Verdict, parse_answer

log = logging.getLogger(__name__)


class EndpointError(StageError):
    """The endpoint failed (after retries), refused the request, or sent a reply that is not a chat completion."""

    code = "endpoint"


def encode_jpeg(rgb: np.ndarray, max_side: int, quality: int) -> str:
    """A data URL (``data:image/jpeg;base64,...``) of RGB uint8 (H, W, 3) shrunk to ``max_side``."""
    s = max_side / max(rgb.shape[:2])
    if s < 1:
        rgb = cv2.resize(rgb, (round(rgb.shape[1] * s), round(rgb.shape[0] * s)), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise EndpointError("JPEG encoding failed")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def build_messages(images: list[np.ndarray], *, max_side: int, quality: int) -> list[dict[str, Any]]:
    """The chat messages: one user turn with the prompt text, then the frames in time order."""
    content: list[dict[str, Any]] = [{"type": "text", "text": PROMPT}]
    content += [{"type": "image_url", "image_url": {"url": encode_jpeg(im, max_side, quality)}} for im in images]
    return [{"role": "user", "content": content}]


@dataclass
class OpenAIBackend:
    url: str
    model: str
    api_key_env: str
    timeout_s: float
    max_retries: int
    backoff_s: float
    max_tokens: int
    temperature: float
    json_mode: bool
    image_side: int
    jpeg_quality: int

    @classmethod
    def from_config(cls, cfg: Any) -> OpenAIBackend:
        if not cfg.model:
            raise EndpointError("prefilter.model must name the served model for the openai backend")
        return cls(
            cfg.base_url.rstrip("/") + "/chat/completions",
            cfg.model,
            cfg.api_key_env,
            cfg.timeout_s,
            cfg.max_retries,
            cfg.backoff_s,
            cfg.max_tokens,
            cfg.temperature,
            cfg.json_mode,
            cfg.image_side,
            cfg.jpeg_quality,
        )

    def request_body(self, images: list[np.ndarray]) -> dict[str, Any]:
        body: dict[str, Any] = {
            "model": self.model,
            "messages": build_messages(images, max_side=self.image_side, quality=self.jpeg_quality),
            "max_tokens": self.max_tokens,
            "temperature": self.temperature,
        }
        if self.json_mode:
            body["response_format"] = {"type": "json_object"}
        return body

    def _headers(self) -> dict[str, str]:
        headers = {"Content-Type": "application/json"}
        key = os.environ.get(self.api_key_env, "") if self.api_key_env else ""
        if key:
            headers["Authorization"] = f"Bearer {key}"
        return headers

    def post(self, body: dict[str, Any]) -> tuple[dict[str, Any], int]:
        """POST with retries; (decoded JSON reply, attempts made)."""
        data = json.dumps(body).encode()
        delay, last = self.backoff_s, ""
        for attempt in range(1, self.max_retries + 2):
            req = urllib.request.Request(self.url, data=data, headers=self._headers(), method="POST")
            try:
                with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                    text = resp.read().decode("utf-8", errors="replace")
                try:
                    return json.loads(text), attempt
                except json.JSONDecodeError:
                    raise EndpointError(f"{self.url} sent a non-JSON reply: {text[:200]!r}") from None
            except urllib.error.HTTPError as exc:
                detail = exc.read()[:200].decode("utf-8", errors="replace")
                if exc.code < 500 and exc.code != 429:
                    raise EndpointError(f"{self.url} answered HTTP {exc.code}: {detail}") from None
                last = f"HTTP {exc.code}: {detail}"
            except TimeoutError as exc:
                last = f"timed out after {self.timeout_s} s ({exc})"
            except urllib.error.URLError as exc:
                if isinstance(exc.reason, TimeoutError | socket.timeout):
                    last = f"timed out after {self.timeout_s} s"
                else:
                    last = f"connection failed: {exc.reason}"
            except (ConnectionError, OSError) as exc:
                last = f"connection failed: {exc}"
            if attempt <= self.max_retries:
                log.warning("%s attempt %d failed (%s); retrying in %.1f s", self.url, attempt, last, delay)
                time.sleep(delay)
                delay *= 2
        raise EndpointError(f"{self.url} failed after {self.max_retries + 1} attempts: {last}")

    def classify(self, images: list[np.ndarray]) -> tuple[Verdict, dict[str, Any]]:
        """Verdict for the clip shown by ``images`` (RGB uint8, time order) and {attempts}.

        Raises:
            EndpointError: the server failed or refused; InvalidAnswer: the reply breaks the schema.
        """
        reply, attempts = self.post(self.request_body(images))
        try:
            content = reply["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError):
            raise EndpointError(f"reply is not a chat completion: {json.dumps(reply)[:200]}") from None
        if not isinstance(content, str):
            raise InvalidAnswer("message content is not a string", json.dumps(content))
        return parse_answer(content), {"attempts": attempts}
