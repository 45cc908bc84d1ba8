"""The label run end to end with the real adapters: a tiny YOLOE export and a loopback model server."""

import json
import re
import subprocess

import duckdb
import yaml
from typer.testing import CliRunner

from oval.cli.main import app
from tests.adapters.loopback import Loopback, chat_answer, image_of, text_of
from tests.adapters.tiny_onnx import yoloe_nms_layout

runner = CliRunner()


def _answer(path, req, headers):
    if path == "/chat/completions":  # DAM
        assert image_of(req)[1].shape[2] == 4
        return chat_answer("A large red chair stands in the middle of the room.")
    schema = req.get("response_format", {}).get("json_schema", {}).get("schema", {})
    props = schema.get("properties", {})
    if "label" in props:
        return chat_answer(json.dumps({"label": "red chair", "description": "A red chair in the middle."}))
    if "synonyms" in props:
        return chat_answer(json.dumps({"synonyms": ["red seat"], "hard_negatives": ["red stool"]}))
    if "verdict" in props:
        return chat_answer(json.dumps({"reason": "a red chair is at the point", "verdict": "accept"}))
    if "Reply with OK" in text_of(req):
        return chat_answer("OK")
    return 400, {"error": f"unexpected request {list(props)}"}


def test_label_with_real_adapters_through_ray(ray_session, demo_root, tmp_path, monkeypatch):
    monkeypatch.setenv("OVAL_E2E_KEY", "sk-e2e-recognisable-0042")
    (tmp_path / "yoloe.onnx").write_bytes(yoloe_nms_layout())
    with Loopback(_answer) as server:
        models = {
            "detector": {"path": "yoloe.onnx", "providers": ["CPUExecutionProvider"]},
            "captioner": {"base_url": server.url, "model": "describe_anything_model"},
            "condenser": {"base_url": server.url + "/v1", "model": "qwen3", "api_key_env": "OVAL_E2E_KEY"},
            "judge": {"base_url": server.url + "/v1", "model": "qwen3-vl", "api_key_env": "OVAL_E2E_KEY"},
        }
        (tmp_path / "models.yaml").write_text(yaml.safe_dump(models))
        check = runner.invoke(app, ["check-models", "--config", str(tmp_path / "models.yaml")])
        assert check.exit_code == 0, check.output
        assert check.output.count("ok") == 4 and "CPUExecutionProvider" in check.output
        run_dir = tmp_path / "run"
        args = [
            "label",
            "demo",
            "--root",
            demo_root,
            "--run-dir",
            str(run_dir),
            "--limit",
            "4",
            "--adapters",
            "real",
            "--models-config",
            str(tmp_path / "models.yaml"),
        ]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        paths = {p for p, _, _ in server.requests}
    rows = duckdb.sql(
        f"select label, verdict, synonyms, anchor_x, anchor_y from '{run_dir}/annotations/*.parquet'"
    ).fetchall()
    # One chair per image, where the tiny detector put it (x 240..400, y 80..240 of 640x480), labeled by Qwen.
    assert len(rows) == 4 and all(r[:3] == ("red chair", "accept", ["red seat"]) for r in rows)
    assert all(375 <= x <= 625 and 166 <= y <= 500 for *_, x, y in rows)
    assert paths == {"/chat/completions", "/v1/chat/completions"}
    leaked = subprocess.run(["grep", "-rl", "sk-e2e-recognisable", str(run_dir)], capture_output=True, text=True)
    assert leaked.stdout == ""  # the key is in no file the run wrote
    identities = json.loads((run_dir / "run.json").read_text())
    assert identities["config"]["models"]["judge"]["api_key_env"] == "OVAL_E2E_KEY"
    # How the detector actually ran is recorded per shard and shown by `oval status`, outside the fingerprint.
    marker = json.loads(next((run_dir / "_commits" / "proposals").glob("shard-*.json")).read_text())
    assert marker["stats"]["runtime"] == {"detector": {"provider": "CPUExecutionProvider"}}
    status = runner.invoke(app, ["status", str(run_dir)])
    assert "propose ran detector provider CPUExecutionProvider (1 shard(s))" in status.output, status.output


def test_two_shards_in_flight_keep_the_captioner_busy_and_change_no_output(ray_session, demo_root, tmp_path):
    """With `resources.describe.shards_in_flight: 2`, one describe worker sends the next shard's DAM
    requests while the previous shard's are still out: the server sees two at once, which one shard of one
    object never sends. The annotations are the same rows as with one shard at a time."""
    import threading
    import time

    (tmp_path / "yoloe.onnx").write_bytes(yoloe_nms_layout())
    busy = {"now": 0, "most": 0}
    lock = threading.Lock()

    def slow_dam(path, req, headers):
        if path != "/chat/completions":
            return _answer(path, req, headers)
        with lock:
            busy["now"] += 1
            busy["most"] = max(busy["most"], busy["now"])
        time.sleep(0.4)  # a caption takes a while: what a second shard in flight overlaps
        with lock:
            busy["now"] -= 1
        return _answer(path, req, headers)

    tables, most = {}, {}
    with Loopback(slow_dam) as server:
        models = {
            "detector": {"path": str(tmp_path / "yoloe.onnx"), "providers": ["CPUExecutionProvider"]},
            "captioner": {"base_url": server.url, "model": "describe_anything_model"},
            "condenser": {"base_url": server.url + "/v1", "model": "qwen3"},
            "judge": {"base_url": server.url + "/v1", "model": "qwen3-vl"},
        }
        (tmp_path / "models.yaml").write_text(yaml.safe_dump(models))
        for flight in (1, 2):
            busy.update(now=0, most=0)
            config = tmp_path / f"run-{flight}.yaml"
            resources = {"describe": {"concurrency": 1, "shards_in_flight": flight}}
            config.write_text(yaml.safe_dump({"resources": resources, "shard_size": 1}))
            run_dir = tmp_path / f"run-{flight}"
            args = ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--limit", "6"]
            args += ["--adapters", "real", "--models-config", str(tmp_path / "models.yaml"), "--config", str(config)]
            result = runner.invoke(app, args)
            assert result.exit_code == 0, result.output
            most[flight] = busy["most"]
            tables[flight] = duckdb.sql(
                f"select * from '{run_dir}/annotations/*.parquet' order by object_id"
            ).fetchall()
            markers = [json.loads(p.read_text()) for p in (run_dir / "_commits" / "descriptions").glob("shard-*.json")]
            assert len(markers) == 6
            # A worker with two shards in flight cannot tell whose CPU it spent, so it records none.
            assert all(("cpu_seconds" in m["stats"]) == (flight == 1) for m in markers)
    assert most == {1: 1, 2: 2}
    assert tables[2] == tables[1] and len(tables[1]) == 6


def _label_with_an_outage(demo_root: str, tmp_path, dam_url: str, llm_url: str, down_after: int = 2):
    """`oval label` of 4 demo images in 2 shards with the real adapters, DAM at `dam_url`, retries cut short
    and the captioner taken as down after `down_after` unanswered requests; returns the CLI result and the run
    folder."""
    (tmp_path / "yoloe.onnx").write_bytes(yoloe_nms_layout())
    models = {
        "detector": {"path": str(tmp_path / "yoloe.onnx"), "providers": ["CPUExecutionProvider"]},
        "captioner": {"base_url": dam_url, "model": "describe_anything_model"},
        "condenser": {"base_url": llm_url + "/v1", "model": "qwen3"},
        "judge": {"base_url": llm_url + "/v1", "model": "qwen3-vl"},
    }
    (tmp_path / "models.yaml").write_text(yaml.safe_dump(models))
    retry = {"max_attempts": 2, "initial_backoff_s": 0.01, "down_after": down_after, "down_probe_s": 0.2}
    (tmp_path / "run.yaml").write_text(yaml.safe_dump({"retry": retry, "shard_size": 2}))
    run_dir = tmp_path / "run"
    args = ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), "--limit", "4", "--adapters", "real"]
    args += ["--models-config", str(tmp_path / "models.yaml"), "--config", str(tmp_path / "run.yaml")]
    return runner.invoke(app, args), run_dir


def test_a_captioner_that_is_down_fails_its_shards_whole_and_resume_labels_them(ray_session, demo_root, tmp_path):
    """The DAM server is not running (every connection refused): describe's shards fail as a whole after
    `retry.down_after` unanswered requests, instead of each object being recorded as failed, and once the
    server is up `oval resume` labels them as an uninterrupted run would."""
    from tests.s3_server import free_port

    dam_port = free_port()
    with Loopback(_answer) as server:
        result, run_dir = _label_with_an_outage(demo_root, tmp_path, f"http://127.0.0.1:{dam_port}", server.url)
        assert result.exit_code == 1, result.output
        failed = json.loads((run_dir / "summary.json").read_text())["failed_shards"]
        why = (
            rf"EndpointDown: http://127\.0\.0\.1:{dam_port}: \d requests in a row got no answer \(the last: gave up "
            r"after 2 attempts: Connection error\.\); this shard is left for the next run \(`oval resume RUN` once "
            r"the server answers\)"
        )
        assert len(failed) == 2 and all(re.fullmatch(f"describe shard-0000{s}: {why}", failed[s]) for s in (0, 1))
        assert not list((run_dir / "_commits" / "descriptions").glob("shard-*[0-9].json"))  # nothing committed
        with Loopback(_answer, port=dam_port):
            resumed = runner.invoke(app, ["resume", str(run_dir)])
        assert resumed.exit_code == 0, resumed.output
    rows = duckdb.sql(f"select label, verdict from '{run_dir}/annotations/*.parquet'").fetchall()
    assert rows == [("red chair", "accept")] * 4
    errors = duckdb.sql(f"select count(*) from '{run_dir}/errors/describe/*.parquet'").fetchall()[0][0]
    assert errors == 0  # no object was recorded as failed along the way


def test_a_shard_with_fewer_requests_than_down_after_all_unanswered_fails_whole(ray_session, demo_root, tmp_path):
    """A trial run (--limit 4) with the DAM server not started: each shard's 2 requests are fewer than the 32
    in a row that take an endpoint as down. The run had ended complete with exit 0 and every object a recorded
    failure; a shard none of whose records got an answer now fails as a whole, naming the servers, and
    `oval resume` labels it once the server is up."""
    from tests.s3_server import free_port

    dam_port = free_port()
    with Loopback(_answer) as server:
        dam = f"http://127.0.0.1:{dam_port}"
        result, run_dir = _label_with_an_outage(demo_root, tmp_path, dam, server.url, down_after=32)
        assert result.exit_code == 1, result.output
        servers = ", ".join(sorted([dam, server.url + "/v1"]))  # describe's: the captioner and the condenser
        failed = json.loads((run_dir / "summary.json").read_text())["failed_shards"]
        why = (
            rf"EndpointDown: none of the 2 records of this shard got an answer from {re.escape(servers)} "
            r"\(the first: gave up after 2 attempts: Connection error\.\); this shard "
            r"is left for the next run \(`oval resume RUN` once the server answers\)"
        )
        assert len(failed) == 2 and all(re.fullmatch(f"describe shard-0000{s}: {why}", failed[s]) for s in (0, 1))
        assert not list((run_dir / "_commits" / "descriptions").glob("shard-*[0-9].json"))
        with Loopback(_answer, port=dam_port):
            resumed = runner.invoke(app, ["resume", str(run_dir)])
        assert resumed.exit_code == 0, resumed.output
    rows = duckdb.sql(f"select label, verdict from '{run_dir}/annotations/*.parquet'").fetchall()
    assert rows == [("red chair", "accept")] * 4
    assert duckdb.sql(f"select count(*) from '{run_dir}/errors/describe/*.parquet'").fetchall()[0][0] == 0


def test_an_endpoint_that_refuses_every_request_fails_its_shards_whole(ray_session, demo_root, tmp_path):
    """The condenser's models config names a model the server does not serve: vLLM answers HTTP 404 to every
    request. Each object was recorded as failed and the run ended complete, with exit 0; each shard now fails
    as a whole, saying what is likely wrong, and the next run computes it once the config is right."""
    from tests.s3_server import free_port

    def unknown_model(path, req, headers):
        if path == "/chat/completions":
            return _answer(path, req, headers)
        return 404, {"error": {"message": f"The model `{req['model']}` does not exist.", "code": 404}}

    port = free_port()
    with Loopback(unknown_model, port=port) as server:
        result, run_dir = _label_with_an_outage(demo_root, tmp_path, server.url, server.url, down_after=32)
    assert result.exit_code == 1, result.output
    failed = json.loads((run_dir / "summary.json").read_text())["failed_shards"]
    why = (
        rf"EndpointDown: every one of the 2 records of this shard was refused from {re.escape(server.url)}, "
        rf"{re.escape(server.url)}/v1 \(the first: HTTP 404: .*does not exist.*\): a wrong base_url, model name or "
        r"API key in the models config\? This shard is left for the next run"
    )
    assert len(failed) == 2 and all(re.fullmatch(f"describe shard-0000{s}: {why}", failed[s]) for s in (0, 1))
    with Loopback(_answer, port=port):
        resumed = runner.invoke(app, ["resume", str(run_dir)])
    assert resumed.exit_code == 0, resumed.output
    rows = duckdb.sql(f"select label, verdict from '{run_dir}/annotations/*.parquet'").fetchall()
    assert rows == [("red chair", "accept")] * 4


def test_a_captioner_restarted_mid_run_costs_the_shard_in_flight_only(ray_session, demo_root, tmp_path):
    """The DAM server answers 503 to everything for a while (restarting), then serves: the shard that met the
    outage fails as a whole, the next one waits `down_probe_s`, is answered, and commits in the same run."""
    import threading

    seen, lock = {"dam": 0}, threading.Lock()

    def restarting(path, req, headers):
        if path == "/chat/completions":
            with lock:
                seen["dam"] += 1
                if seen["dam"] <= 4:  # two requests, two attempts each: both unanswered, then it is back
                    return 503, {"error": "the server is restarting"}
        return _answer(path, req, headers)

    with Loopback(restarting) as server:
        result, run_dir = _label_with_an_outage(demo_root, tmp_path, server.url, server.url)
        assert result.exit_code == 1, result.output
        (failed,) = json.loads((run_dir / "summary.json").read_text())["failed_shards"]
        assert re.match(r"describe shard-0000[01]: EndpointDown: .*: 2 requests in a row got no answer", failed)
        assert len(list((run_dir / "_commits" / "descriptions").glob("shard-*[0-9].json"))) == 1  # the other one
        resumed = runner.invoke(app, ["resume", str(run_dir)])
        assert resumed.exit_code == 0, resumed.output
    rows = duckdb.sql(f"select label, verdict from '{run_dir}/annotations/*.parquet'").fetchall()
    assert rows == [("red chair", "accept")] * 4
