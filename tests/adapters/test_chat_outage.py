"""An endpoint that stops answering: the client takes it as down, waits before it sends again, and comes back on
an answer."""

from __future__ import annotations

import time

import pytest

from oval.adapters.base import ModelError
from oval.adapters.real.chat import ChatClient
from oval.adapters.real.language import QwenPools
from oval.adapters.retry import EndpointDown
from oval.config import EndpointConfig, RetryConfig
from tests.adapters.loopback import Loopback, chat_answer
from tests.s3_server import free_port

FAST = {"max_attempts": 2, "initial_backoff_s": 0.01, "max_backoff_s": 0.01}


def _request(text: str = "Say OK.") -> dict:
    return {"messages": [{"role": "user", "content": [{"type": "text", "text": text}]}], "max_tokens": 8}


def test_a_server_that_refuses_every_connection_is_taken_as_down_after_down_after_requests():
    url = f"http://127.0.0.1:{free_port()}/v1"  # nothing listens there: every connection is refused
    client = ChatClient(EndpointConfig(base_url=url, model="m"), RetryConfig(**FAST, down_after=3, down_probe_s=0.3))
    try:
        first = [client.submit(_request()) for _ in range(2)]
        assert all(isinstance(f.result(), ModelError) and f.result().kind == "unavailable" for f in first)
        with pytest.raises(EndpointDown) as err:
            client.submit(_request()).result()
        tripped = time.monotonic()
        message = str(err.value)
        assert message.startswith(f"{url}: 3 requests in a row got no answer (the last: gave up after 2 attempts: ")
        assert message.endswith("); this shard is left for the next run (`oval resume RUN` once the server answers)")
        # While down, a request waits for the probe time, is sent, and (still refused) fails its shard too.
        with pytest.raises(EndpointDown, match=r": 4 requests in a row got no answer"):
            client.submit(_request()).result()
        assert time.monotonic() - tripped >= 0.3
    finally:
        client.close()


def test_an_answer_of_any_kind_shows_the_endpoint_is_up_and_a_probe_brings_it_back():
    state = {"status": 503}

    def answer(path, req, headers):
        return (200, chat_answer("OK")[1]) if state["status"] == 200 else (state["status"], {"error": "no"})

    with Loopback(answer) as server:
        retry = RetryConfig(**FAST, down_after=3, down_probe_s=0.3)
        client = ChatClient(EndpointConfig(base_url=server.url + "/v1", model="m"), retry)
        try:
            # 503 on every attempt twice, then a 400 (an answer, if not a usable one): the count starts again.
            assert [client.submit(_request()).result().kind for _ in range(2)] == ["unavailable"] * 2
            state["status"] = 400
            assert client.submit(_request()).result().kind == "model"
            state["status"] = 503
            assert [client.submit(_request()).result().kind for _ in range(2)] == ["unavailable"] * 2
            with pytest.raises(EndpointDown, match=r": 3 requests in a row got no answer"):
                client.submit(_request()).result()
            tripped, sent = time.monotonic(), len(server.requests)
            state["status"] = 200  # the server is back: the next request waits for the probe time, then is answered
            assert client.submit(_request()).result() == "OK"
            assert server.arrived[sent] - tripped >= 0.3 and len(server.requests) == sent + 1
            started = time.monotonic()
            assert client.submit(_request()).result() == "OK"  # up again: sent at once
            assert time.monotonic() - started < 0.3
        finally:
            client.close()


def test_pools_asked_during_an_outage_are_asked_again_not_remembered_as_failed():
    """Pools are asked once per label per worker; a label whose request got no answer is not cached."""
    import json

    state = {"up": False}

    def answer(path, req, headers):
        if not state["up"]:
            return 503, {"error": "loading"}
        return chat_answer(json.dumps({"synonyms": ["seat"], "hard_negatives": ["stool"]}))

    with Loopback(answer) as server:
        pools = QwenPools(EndpointConfig(base_url=server.url + "/v1", model="m"), RetryConfig(**FAST))
        try:
            (failed,) = pools.pools(["chair"])
            assert isinstance(failed, ModelError) and failed.kind == "unavailable"
            state["up"] = True
            (answered,) = pools.pools(["chair"])
            assert answered.synonyms == ["seat"]
        finally:
            pools.client.close()
