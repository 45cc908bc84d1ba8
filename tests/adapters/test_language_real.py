"""The DAM, Qwen3 and Qwen3-VL adapters against a loopback OpenAI-compatible server (real HTTP)."""

import json
import time
from collections import Counter

import numpy as np

from oval.adapters.base import Condensed, JudgeRequest, ModelError, Verdict
from oval.adapters.real.chat import user_message
from oval.adapters.real.language import DamCaptioner, QwenCondenser, QwenJudge, QwenPools
from oval.config import EndpointConfig, JudgeConfig, RetryConfig, RunConfig

from .loopback import Loopback, chat_answer, image_of, text_of

FAST = RetryConfig(max_attempts=4, initial_backoff_s=0.0)


def _endpoint(server: Loopback, prefix: str = "/v1", **kw) -> EndpointConfig:
    return EndpointConfig(base_url=server.url + prefix, model="m", **kw)


def _scene():
    image = np.full((60, 80, 3), 200, np.uint8)
    mask = np.zeros((60, 80), bool)
    mask[10:30, 20:50] = True
    return image, mask


def test_dam_gets_an_rgba_png_with_the_mask_in_alpha_on_chat_completions_without_v1():
    def answer(path, req, headers):
        assert path == "/chat/completions"
        fmt, pixels = image_of(req)
        assert fmt == "data:image/png;base64" and pixels.shape[2] == 4  # the server asserts RGBA
        assert text_of(req).strip() == "Describe the masked region in detail."
        return chat_answer(f"A region of {(pixels[..., 3] > 0).sum()} pixels.")

    image, mask = _scene()
    with Loopback(answer) as server:
        (caption,) = DamCaptioner(_endpoint(server, prefix=""), FAST).describe(image, [mask])
    assert caption == f"A region of {mask.sum()} pixels."


def test_transient_http_errors_are_retried_and_permanent_ones_are_not():
    seen = Counter()

    def answer(path, req, headers):
        key = text_of(req)
        seen[key] += 1
        if "flaky" in key and seen[key] <= 2:
            return (429, {"error": "slow down"}) if seen[key] == 1 else (503, {"error": "busy"})
        if "bad" in key:
            return 400, {"error": "bad request"}
        return chat_answer(json.dumps({"label": "red chair", "description": "A red chair."}))

    with Loopback(answer) as server:
        results = QwenCondenser(_endpoint(server), FAST, 6).condense(["flaky text", "bad text", "fine text"])
    assert results[0] == Condensed(label="red chair", description="A red chair.") and results[2] == results[0]
    assert isinstance(results[1], ModelError) and results[1].kind == "model" and results[1].attempts == 1
    assert seen[next(k for k in seen if "flaky" in k)] == 3  # 429, 503, then the answer


def test_condenser_asks_for_json_schema_without_thinking_and_re_asks_invalid_json():
    calls = Counter()

    def answer(path, req, headers):
        assert req["response_format"]["type"] == "json_schema"
        assert set(req["response_format"]["json_schema"]["schema"]["properties"]) == {"label", "description"}
        assert req["chat_template_kwargs"] == {"enable_thinking": False}
        key = text_of(req)
        calls[key] += 1
        if "never" in key:
            return chat_answer("this is not json")
        if calls[key] == 1:
            return chat_answer('{"label": "red chair"')  # truncated JSON the first time
        return chat_answer(json.dumps({"label": "red chair", "description": "A red chair."}))

    with Loopback(answer) as server:
        good, bad = QwenCondenser(_endpoint(server, parse_attempts=2), FAST, 6).condense(["a chair", "never valid"])
    assert isinstance(good, Condensed) and good.label == "red chair"
    assert isinstance(bad, ModelError) and bad.kind == "parse" and bad.attempts == 2


def test_long_or_cut_off_answers_are_errors_not_labels():
    def answer(path, req, headers):
        if "long" in text_of(req):
            return chat_answer("x" * 500)
        return chat_answer("A red chair", finish_reason="length")

    image, mask = _scene()
    with Loopback(answer) as server:
        cap = DamCaptioner(_endpoint(server, prefix="", max_response_chars=100), FAST)
        (cut,) = cap.describe(image, [mask])
        (long,) = QwenCondenser(_endpoint(server, max_response_chars=100), FAST, 6).condense(["long"])
    assert isinstance(cut, ModelError) and cut.kind == "too_long"
    assert isinstance(long, ModelError) and long.kind == "too_long"


def _requests(n: int) -> list[JudgeRequest]:
    return [
        JudgeRequest(
            object_id=f"o{i}",
            anchor_px=(20 + 10 * i, 30),
            anchor=(250 + 125 * i, 500),
            label="red chair",
            description="A red chair.",
        )
        for i in range(n)
    ]


def test_judge_switches_change_the_request():
    sent = []

    def answer(path, req, headers):
        sent.append(req)
        schema = req["response_format"]["json_schema"]["schema"]
        if "verdicts" in schema["properties"]:
            n = schema["properties"]["verdicts"]["minItems"]
            return chat_answer(
                json.dumps({"verdicts": [{"index": i, "reason": "r", "verdict": "accept"} for i in range(1, n + 1)]})
            )
        body = (
            {"verdict": "reject"}
            if "reason" not in schema["properties"]
            else {"reason": "it is a chair", "verdict": "accept"}
        )
        return chat_answer(json.dumps(body))

    image = np.full((60, 80, 3), 200, np.uint8)
    with Loopback(answer) as server:
        endpoint = _endpoint(server)
        first = QwenJudge(endpoint, FAST, JudgeConfig(reasoning="first", image="annotated", pixel_grounding=True))
        verdicts = first.judge(image, _requests(2))
        assert verdicts == [Verdict(verdict="accept", reason="it is a chair")] * 2
        # Requests run concurrently, so find the one about object 1 (pixel (30, 30) of 80x60) by its text:
        # pixel grounding gives pixel coordinates of the picture sent.
        (req,) = [r for r in sent if "Look at the pixel (30, 30) of this 80x60 image." in text_of(r)]
        assert list(req["response_format"]["json_schema"]["schema"]["properties"]) == ["reason", "verdict"]
        # The paper's criterion (section "The OVAL data pipeline"): relevance and consistency with the visual
        # evidence, fine-grained clutter and incorrect labels or descriptions rejected.
        for word in ("relevant and consistent", "clutter", "the label names", "the description fits"):
            assert word in text_of(req), word
        fmt, pixels = image_of(req)
        assert fmt == "data:image/jpeg;base64" and pixels[30, 30, 0] > 180 and pixels[30, 30, 1] < 120  # red dot drawn
        sent.clear()
        none = QwenJudge(endpoint, FAST, JudgeConfig(reasoning="none", votes=3, pixel_grounding=False))
        assert none.judge(image, _requests(1)) == [Verdict(verdict="reject", reason="rejected")]
        assert len(sent) == 3 and all("coordinates" not in text_of(r) for r in sent)
        assert all(r["temperature"] >= 0.7 for r in sent)  # votes need sampling
        sent.clear()
        batch = QwenJudge(endpoint, FAST, JudgeConfig(query_mode="per_image"))
        assert [v.verdict for v in batch.judge(image, _requests(3))] == ["accept"] * 3 and len(sent) == 1
        assert "relevant and consistent" in text_of(sent[0]) and "its description fits" in text_of(sent[0])
        sent.clear()
        zoom = QwenJudge(endpoint, FAST, JudgeConfig(zoom=0.5, super_resolution=True))
        zoom.judge(image, _requests(1))
        assert image_of(sent[-1])[1].shape[:2] == (60, 80)  # a 40x30 crop, upscaled 2x
        assert "Look at the pixel (40, 30) of this 80x60 image." in text_of(sent[-1])  # (20, 15) in the crop, x2
        sent.clear()
        # Super-resolution is its own switch: without zoom, the small 80x60 picture itself is upscaled.
        sr = QwenJudge(endpoint, FAST, JudgeConfig(super_resolution=True))
        sr.judge(image, _requests(1))
        assert image_of(sent[-1])[1].shape[:2] == (120, 160)


def test_pools_are_asked_once_per_label():
    calls = []

    def answer(path, req, headers):
        calls.append(text_of(req))
        return chat_answer(json.dumps({"synonyms": ["seat"], "hard_negatives": ["stool"]}))

    with Loopback(answer) as server:
        pools = QwenPools(_endpoint(server), FAST)
        out = pools.pools(["red chair", "red chair", "lamp"])
        pools.pools(["lamp"])
    assert [p.synonyms for p in out] == [["seat"]] * 3 and len(calls) == 2


def test_the_api_key_is_sent_but_never_stored(monkeypatch):
    monkeypatch.setenv("OVAL_TEST_KEY", "sk-test-secret-4711")

    def answer(path, req, headers):
        assert headers["authorization"] == "Bearer sk-test-secret-4711"
        return chat_answer(json.dumps({"label": "red chair", "description": "A red chair."}))

    with Loopback(answer) as server:
        endpoint = _endpoint(server, api_key_env="OVAL_TEST_KEY")
        condenser = QwenCondenser(endpoint, FAST, 6)
        assert isinstance(condenser.condense(["x"])[0], Condensed)
        run = RunConfig(
            dataset="demo", root="/x", run_dir="/y", adapters="real", models={"condenser": endpoint.model_dump()}
        )
    assert "sk-test-secret" not in run.model_dump_json() + json.dumps(condenser.identity()) + repr(
        condenser.client._key
    )


def test_a_50_mb_response_is_refused_before_it_is_read():
    huge = "x" * (50 * 1024 * 1024)

    def answer(path, req, headers):
        return chat_answer(huge)

    with Loopback(answer) as server:
        (result,) = QwenCondenser(_endpoint(server), FAST, 6).condense(["anything"])
    assert isinstance(result, ModelError) and result.kind == "too_large" and "byte cap" in result.message


def test_the_judge_encodes_each_distinct_picture_once(monkeypatch):
    """A plain, unzoomed judge sends every object of an image the same picture: one JPEG per image, not one
    per object and vote (the encode was most of the judge's own CPU)."""
    import oval.adapters.real.language as language

    encodes = []
    real = language.jpeg_data_url
    monkeypatch.setattr(language, "jpeg_data_url", lambda image: encodes.append(image.shape) or real(image))

    def answer(path, req, headers):
        return chat_answer(json.dumps({"reason": "it is a chair", "verdict": "accept"}))

    image = np.full((60, 80, 3), 200, np.uint8)
    with Loopback(answer) as server:
        plain = QwenJudge(_endpoint(server), FAST, JudgeConfig(image="plain", votes=3))
        assert len(plain.judge_many([(image, _requests(3)), (image.copy(), _requests(2))])) == 2
        assert len(encodes) == 2 and len(server.requests) == 15
        encodes.clear()
        drawn = QwenJudge(_endpoint(server), FAST, JudgeConfig(image="annotated"))
        drawn.judge(image, _requests(3))
        assert len(encodes) == 3  # each object's picture has its own dot


def test_the_server_adapters_report_each_record_as_its_answers_come_back():
    """The live bars move per record: DAM calls `done(1)` per caption, the judge once per object when all
    of its votes are back (3 votes: 15 answers, 5 objects), including an object whose answers all failed."""

    def answer(path, req, headers):
        if "broken lamp" in text_of(req):
            return 400, {"error": "bad request"}
        if "response_format" in req:
            return chat_answer(json.dumps({"reason": "it is a chair", "verdict": "accept"}))
        return chat_answer("A grey region of the wall.")

    image, mask = _scene()
    with Loopback(answer) as server:
        captioned: list[int] = []
        DamCaptioner(_endpoint(server), FAST).describe_many([(image, [mask, mask]), (image, [mask])], captioned.append)
        assert captioned == [1, 1, 1]
        judged: list[int] = []
        judge = QwenJudge(_endpoint(server), FAST, JudgeConfig(image="plain", votes=3))
        failing = [_requests(1)[0], _requests(2)[1].model_copy(update={"label": "broken lamp"})]
        verdicts = judge.judge_many([(image, _requests(3)), (image.copy(), failing)], judged.append)
        assert judged == [1] * 5 and len(server.requests) == 15 + 3
        per_image: list[int] = []
        QwenJudge(_endpoint(server), FAST, JudgeConfig(query_mode="per_image")).judge_many(
            [(image, _requests(3)), (image, _requests(2))], per_image.append
        )
        assert per_image == [3, 2]
    assert [isinstance(v, ModelError) for group in verdicts for v in group] == [False] * 4 + [True]


def test_one_client_keeps_its_connections_across_batches():
    """Three batches through one ChatClient: one HTTP client, and no more TCP connections than requests in
    flight (a client per batch opened 3 x 8 of them)."""
    from oval.adapters.real.chat import ChatClient

    def answer(path, req, headers):
        time.sleep(0.02)
        return chat_answer("ok")

    with Loopback(answer) as server:
        client = ChatClient(_endpoint(server, max_concurrency=8), FAST)
        for _ in range(3):
            assert client.run_all([{"messages": user_message(f"q{i}")} for i in range(40)]) == ["ok"] * 40
        client.close()
    assert client.clients_made == 1 and len(server.requests) == 120
    assert len(server.connections) <= 8, len(server.connections)


def test_dam_requests_are_sent_while_the_rest_of_the_shard_is_encoded(monkeypatch):
    """Streaming: the first request reaches the server before the last image is encoded, and no more than
    twice max_concurrency encoded requests are held at a time."""
    import threading

    import oval.adapters.real.language as language

    real = language.RequestImages.url
    encoded: list[float] = []
    holding, most = [0], [0]
    lock = threading.Lock()

    def slow_encode(images, k):
        time.sleep(0.05)
        url = real(images, k)
        with lock:
            encoded.append(time.monotonic())
            holding[0] += 1
            most[0] = max(most[0], holding[0])
        return url

    def answer(path, req, headers):
        time.sleep(0.1)
        with lock:
            holding[0] -= 1
        return chat_answer("A grey region of the wall.")

    monkeypatch.setattr(language.RequestImages, "url", slow_encode)
    image, mask = _scene()
    with Loopback(answer) as server:
        dam = DamCaptioner(_endpoint(server, max_concurrency=2), FAST)
        captions = dam.describe_many([(image, [mask] * 12), (image, [mask] * 12)])
    assert [len(c) for c in captions] == [12, 12] and len(server.requests) == 24
    assert min(server.arrived) < max(encoded) - 0.3, "nothing was sent until every image was encoded"
    assert most[0] <= 2 * 2 + 1, most[0]  # 2 x max_concurrency, plus one answer on its way back


def test_the_vllm_like_server_batches_up_to_its_limit_and_queues_the_rest():
    """The benchmark's server model: 12 requests at once against a batch limit of 4 decode at most 4
    together, each for its answer's token count of steps, and all are answered."""
    from oval.adapters.real.chat import ChatClient

    from .loopback import ContinuousBatching

    model = ContinuousBatching(batch_limit=4, step_s=0.005, step_per_seq_s=0.0, tokens=3)
    with Loopback(model) as server:
        client = ChatClient(_endpoint(server, max_concurrency=12), FAST)
        answers = client.run_all([{"messages": user_message(f"q{i}")} for i in range(12)])
        client.close()
    assert answers == [model.text] * 12 and model.peak == 4
    assert abs(model.busy() - 12 * 3 * 0.005) < 0.05  # every request decoded for its 3 steps
    assert model.max_rate == 4 / (3 * 0.005)


def test_a_forked_child_starts_its_own_loop():
    """A process forked after the client started (multiprocessing's fork) must not wait on the parent's
    loop thread, which does not exist in the child."""
    import os
    import signal

    from oval.adapters.real.chat import ChatClient

    with Loopback(lambda path, req, headers: chat_answer("ok")) as server:
        client = ChatClient(_endpoint(server), FAST)
        assert client.run_all([{"messages": user_message("before")}]) == ["ok"]
        pid = os.fork()
        if pid == 0:  # the child: exit 0 only if its request is answered, killed by SIGALRM if it hangs
            signal.alarm(30)
            try:
                os._exit(0 if client.run_all([{"messages": user_message("child")}]) == ["ok"] else 1)
            except BaseException:
                os._exit(2)
        _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
