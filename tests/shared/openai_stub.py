"""A stand-in for an OpenAI-compatible chat server: a real HTTP server on a free loopback port.

The chat backend is tested over a real socket (not a mocked transport) so that timeouts,
refused connections and HTTP errors are the ones httpx really raises. The server records
every request and answers according to `mode`, which a test sets:

    ok           scores from a rule: 0.9 for candidates whose description contains the goal's
                 last word, 0.1 for the others (usage.prompt_tokens = 123); for a request
                 without a response_format (a summary), the fixed phrase
    slow         waits `slow_s` before answering (longer than the client's timeout)
    500          HTTP 500 with a plain-text body
    garbage      content "I think the bench"
    unknown_ids  scores only for ids that are not among the candidates
    fenced       the "ok" answer inside a ```json fence
    summary      content SUMMARY_PHRASE
    content      content `stub.content`, verbatim

It runs in a daemon thread, listens on 127.0.0.1 only, and shuts itself down after
`lifetime_s` even if a test forgets to stop it.
"""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

SUMMARY_PHRASE = "a quiet corner with benches"
PROMPT_TOKENS = 123
MODES = ("ok", "slow", "500", "garbage", "unknown_ids", "fenced", "summary", "content")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rule_scores(user_content: str) -> list[dict[str, Any]]:
    document = json.loads(user_content)
    words = document["goal"].lower().split()
    last = words[-1] if words else ""
    return [
        {"id": c["id"], "score": 0.9 if last and last in c["description"].lower() else 0.1}
        for c in document["candidates"]
    ]


def rule_parse(user_content: str) -> dict[str, Any]:
    """The instruction read by the project's own rules, in the schema a model answers in."""
    import math

    from shared.spatial_phrases import parse_spatial

    parsed = parse_spatial(json.loads(user_content)["instruction"])
    return {"target": parsed.target, "route": None if parsed.route is None else parsed.route.model_dump(),
            "relations": [{"kind": r.kind, "anchors": r.anchors,
                           "bearing": None if r.bearing is None else math.degrees(r.bearing)} for r in parsed.relations]}


class OpenAIStub:
    def __init__(self, mode: str = "ok", slow_s: float = 3.0, lifetime_s: float = 60.0) -> None:
        self.mode = mode
        self.slow_s = slow_s
        self.content = ""
        self.requests: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        stub = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:  # noqa: N802 (the stdlib's name)
                length = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(length)
                try:
                    body = json.loads(raw)
                except ValueError:
                    body = None
                with stub._lock:
                    stub.requests.append(
                        {"path": self.path, "headers": {k.lower(): v for k, v in self.headers.items()}, "body": body}
                    )
                if self.path != "/v1/chat/completions":
                    return self._send(404, b"not found", "text/plain")
                status, payload = stub.answer(body)
                if status == "slow":
                    # Wakes early when the stub stops, so no thread outlives the test by long.
                    if stub._stopping.wait(stub.slow_s):
                        return
                    status, payload = 200, stub.ok_answer(body)
                if isinstance(payload, bytes):
                    return self._send(status, payload, "text/plain")
                self._send(status, json.dumps(payload).encode(), "application/json")

            def _record_only(self) -> None:
                # a chat client only POSTs; anything else that reaches the stub is recorded all
                # the same (a test that nothing else is asked of it counts on every request)
                length = int(self.headers.get("Content-Length") or 0)
                raw = self.rfile.read(length) if length else b""
                with stub._lock:
                    stub.requests.append({"path": self.path, "method": self.command,
                                          "headers": {k.lower(): v for k, v in self.headers.items()},
                                          "body": raw.decode(errors="replace")})
                self._send(404, b"not found", "text/plain")

            do_GET = do_PUT = do_DELETE = do_PATCH = do_HEAD = _record_only  # noqa: N815

            def _send(self, status: int, data: bytes, content_type: str) -> None:
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", content_type)
                    self.send_header("Content-Length", str(len(data)))
                    self.end_headers()
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (its timeout); nothing to tell it

            def log_message(self, format: str, *args: Any) -> None:  # noqa: A002
                pass

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self.port = self._server.server_address[1]
        self.base_url = f"http://127.0.0.1:{self.port}/v1"
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
        self._watchdog = threading.Timer(lifetime_s, self.stop)
        self._watchdog.daemon = True

    # --- answers ----------------------------------------------------------------------------

    @staticmethod
    def completion(content: str) -> dict[str, Any]:
        return {
            "id": "chatcmpl-stub",
            "object": "chat.completion",
            "model": "stub",
            "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": PROMPT_TOKENS, "completion_tokens": 10, "total_tokens": PROMPT_TOKENS + 10},
        }

    def ok_answer(self, body: Any) -> dict[str, Any]:
        if "response_format" not in body:
            return self.completion(SUMMARY_PHRASE)
        user = body["messages"][-1]["content"]
        if "instruction" in json.loads(user):
            return self.completion(json.dumps(rule_parse(user)))
        return self.completion(json.dumps({"scores": rule_scores(user)}))

    def bodies_of(self, kind: str) -> list[dict[str, Any]]:
        """The bodies of the requests of one kind: "scores", "spatial_query" (an instruction
        parsed) or "summary"."""
        out = []
        for body in self.bodies():
            if not isinstance(body, dict):
                continue
            fmt = body.get("response_format")
            name = "summary" if fmt is None else fmt.get("json_schema", {}).get("name")
            if name == kind:
                out.append(body)
        return out

    def answer(self, body: Any) -> tuple[int | str, dict[str, Any] | bytes]:
        mode = self.mode
        if mode == "500":
            return 500, b"internal error: the model fell over"
        if mode == "slow":
            return "slow", b""
        if mode == "garbage":
            return 200, self.completion("I think the bench")
        if mode == "summary":
            return 200, self.completion(SUMMARY_PHRASE)
        if mode == "content":
            return 200, self.completion(self.content)
        if not isinstance(body, dict) or "messages" not in body:
            return 400, b"bad request"
        if mode == "unknown_ids":
            n = len(json.loads(body["messages"][-1]["content"]).get("candidates", [])) or 1
            return 200, self.completion(json.dumps({"scores": [{"id": f"nope-{i}", "score": 0.8} for i in range(n)]}))
        answer = self.ok_answer(body)
        if mode == "fenced":
            content = answer["choices"][0]["message"]["content"]
            answer["choices"][0]["message"]["content"] = f"```json\n{content}\n```"
        return 200, answer

    # --- life -------------------------------------------------------------------------------

    def start(self) -> OpenAIStub:
        self._thread.start()
        self._watchdog.start()
        return self

    def stop(self) -> None:
        with self._lock:
            if self._stopping.is_set():
                return
            self._stopping.set()
        self._watchdog.cancel()
        if self._thread.is_alive():
            self._server.shutdown()
        self._server.server_close()

    def bodies(self) -> list[dict[str, Any]]:
        with self._lock:
            return [r["body"] for r in self.requests]


@contextmanager
def running_stub(mode: str = "ok", **kwargs: Any) -> Iterator[OpenAIStub]:
    stub = OpenAIStub(mode, **kwargs).start()
    try:
        yield stub
    finally:
        stub.stop()
