"""Config input is bounded and validated; a rejected command leaves nothing behind."""

from __future__ import annotations

import time

import pytest
from typer.testing import CliRunner

from oval.cli.main import app

runner = CliRunner()

# Nine levels of ten aliases each: 10^9 strings once expanded, from a file of about 700 bytes.
BOMB = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(8)
)


def _label(tmp_path, demo_root, *extra):
    run_dir = tmp_path / "run"
    result = runner.invoke(app, ["label", "demo", "--root", demo_root, "--run-dir", str(run_dir), *extra])
    return result, run_dir


def test_a_yaml_bomb_is_refused_at_once_naming_the_file(tmp_path, demo_root):
    cfg = tmp_path / "bomb.yaml"
    cfg.write_text(BOMB)
    started = time.perf_counter()
    result, run_dir = _label(tmp_path, demo_root, "--config", str(cfg))
    assert time.perf_counter() - started < 10  # parsing it would take minutes and all memory
    assert result.exit_code == 2
    assert f"error: {cfg}: cannot read config: line 2, column 8: aliases (*a) are not allowed" in result.output
    assert not run_dir.exists()


@pytest.mark.parametrize(
    ("name", "text", "why"),
    [
        ("bad.yaml", "not: [valid", "line 1, column 12: expected ',' or ']', but got '<stream end>' (while parsing a "
                                    "flow sequence)"),
        ("indent.yaml", "a: 1\n  b: 2\n", "line 2, column 4: mapping values are not allowed here"),
        ("bad.json", '{"shard_size": 4,}', "line 1, column 18: Expecting property name enclosed in double quotes"),
    ],
)  # fmt: skip
def test_a_malformed_config_file_is_one_line_naming_where_in_it(tmp_path, demo_root, name, text, why):
    """PyYAML's own message is five lines, with `<unicode string>` where the file's name should be."""
    cfg = tmp_path / name
    cfg.write_text(text)
    result, run_dir = _label(tmp_path, demo_root, "--config", str(cfg))
    assert result.exit_code == 2
    assert result.output == f"error: {cfg}: cannot read config: {why}\n"
    assert not run_dir.exists()


def test_an_oversized_config_file_is_refused(tmp_path, demo_root):
    cfg = tmp_path / "huge.yaml"
    cfg.write_text("# padding\n" * 200_000)
    result, run_dir = _label(tmp_path, demo_root, "--config", str(cfg))
    assert result.exit_code == 2 and "a config file may hold at most 1048576" in result.output
    assert str(cfg) in result.output and not run_dir.exists()


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("exclude: [1]\n", "exclude: must be a list of file paths, got [1]"),
        ('exclude: "abc"\n', "exclude: must be a list of file paths, got 'abc'"),
        ("shard_sise: 5\n", "shard_sise: unknown key; did you mean 'shard_size'?"),
        ("judge: {reasonin: none}\n", "judge.reasonin: unknown key; did you mean 'judge.reasoning'?"),
        ("judge: {image: plan}\n", "judge.image: 'plan' is not one of plain, annotated; did you mean 'plain'?"),
        (
            "resources: {pools: {shards_in_flight: 2}}\n",
            "resources: pools.shards_in_flight is 2: only describe and judge work on several shards at once",
        ),
        (
            "resources: {fuse: [judge], judge: {concurrency: 4}}\n",
            "resources: judge is fused into the workers of describe, so its own resources are not used: remove "
            "resources.judge, or judge from resources.fuse",
        ),
        (
            "resources: {fuse: [judge, pools], describe: {shards_in_flight: 2}}\n",
            "resources: pools is fused into describe, whose workers take several shards at once: pools works on "
            "one shard at a time",
        ),
        (
            "resources: {fuse: [propose]}\n",
            "resources.fuse.0: 'propose' is not one of anchor, describe, judge, pools, annotate",
        ),
    ],
)
def test_a_wrong_config_key_is_one_line_naming_the_file_and_the_key(tmp_path, demo_root, yaml_text, message):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml_text)
    result, run_dir = _label(tmp_path, demo_root, "--config", str(cfg))
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: invalid config: ") and f"{cfg}: {message}" in result.output
    assert "Traceback" not in result.output and "errors.pydantic.dev" not in result.output
    assert not run_dir.exists()


@pytest.mark.parametrize("limit", ["100000000000000000000000000", "0", "-5"])
def test_an_absurd_limit_is_a_usage_error_that_leaves_nothing_behind(tmp_path, demo_root, limit):
    result, run_dir = _label(tmp_path, demo_root, "--limit", limit)
    assert result.exit_code == 2, result.output
    assert "error: invalid config: --limit: Input should be" in result.output and f"(got {limit})" in result.output
    assert "Traceback" not in result.output
    assert not run_dir.exists()  # no run directory, so no .lock either


def test_a_misspelt_choice_on_the_command_line_names_the_flag_and_suggests(tmp_path, demo_root):
    result, run_dir = _label(tmp_path, demo_root, "--proposer", "dnese")
    assert result.exit_code == 2
    assert (
        result.output
        == "error: invalid config: --proposer: 'dnese' is not one of sparse, dense; did you mean 'dense'?\n"
    )
    assert not run_dir.exists()


def test_a_dataset_with_no_frames_leaves_no_run_directory(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    run_dir = tmp_path / "run"
    result = runner.invoke(app, ["label", "folder", "--root", str(empty), "--run-dir", str(run_dir)])
    assert result.exit_code == 2 and "no images under" in result.output
    assert not run_dir.exists()
