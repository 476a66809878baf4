"""The one stage runtime: content fingerprint, skip, staging + marker, the overwrite rule, resume."""

import os

import pytest

from nvsaug import stage


def _inputs(tmp_path):
    src = tmp_path / "src"
    (src / "sub").mkdir(parents=True)
    (src / "a.txt").write_text("a")
    (src / "sub" / "b.txt").write_text("b")
    (src / ".cache").write_text("ignored")
    return src


def _builder(calls):
    def build(dst):
        calls.append(dst)
        assert not dst.exists() and dst.name == "OUT"  # the staging folder keeps OUT's name
        dst.mkdir()
        (dst / "result.txt").write_text(str(len(calls)))
    return build


def test_fingerprint_follows_content_not_paths_or_mtimes(tmp_path):
    src = _inputs(tmp_path)
    fp = stage.fingerprint({"k": 1}, {"src": src})
    os.utime(src / "a.txt", (1, 1))
    (src / ".cache").write_text("hidden files are internal caches")
    assert stage.fingerprint({"k": 1}, {"src": src}) == fp
    copy = tmp_path / "copy"
    copy.mkdir()
    for p in src.rglob("*"):
        if p.is_file():
            (copy / p.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
            (copy / p.relative_to(src)).write_bytes(p.read_bytes())
    assert stage.fingerprint({"k": 1}, {"src": copy}) == fp        # same content elsewhere
    assert stage.fingerprint({"k": 2}, {"src": src}) != fp
    (src / "sub" / "b.txt").write_text("B")
    assert stage.fingerprint({"k": 1}, {"src": src}) != fp


def test_run_skips_refuses_and_overwrites(tmp_path):
    src = _inputs(tmp_path)
    out, calls = tmp_path / "OUT", []
    stage.run("demo", out, {"k": 1}, {"src": src}, _builder(calls))
    marker = (out / stage.MARKER).read_bytes()
    assert (out / "result.txt").read_text() == "1" and not stage.staging_path(out).parent.exists()
    stage.run("demo", out, {"k": 1}, {"src": src}, _builder(calls))
    assert len(calls) == 1 and (out / stage.MARKER).read_bytes() == marker   # a no-op
    with pytest.raises(stage.StageError, match=r"OUT: holds an earlier demo run with other inputs or options; .*--overwrite"):
        stage.run("demo", out, {"k": 2}, {"src": src}, _builder(calls))
    assert (out / "result.txt").read_text() == "1"
    stage.run("demo", out, {"k": 2}, {"src": src}, _builder(calls), overwrite=True)
    assert (out / "result.txt").read_text() == "2" and stage.read_marker(out)["config"] == {"k": 2}
    other = tmp_path / "other"
    other.mkdir()
    (other / "x").write_text("x")
    with pytest.raises(stage.StageError, match="not a finished nvsaug stage output"):
        stage.run("demo", other, {}, {}, _builder(calls))


def test_failed_build_leaves_out_untouched_and_resumable_stage_keeps_its_partial(tmp_path):
    src = _inputs(tmp_path)
    out = tmp_path / "OUT"
    stage.run("demo", out, {"k": 1}, {"src": src}, _builder([]))

    def fail(dst):
        dst.mkdir()
        (dst / "part1").write_text("done")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        stage.run("demo", out, {"k": 2}, {"src": src}, fail, overwrite=True, resumable=True)
    assert (out / "result.txt").read_text() == "1" and stage.read_marker(out)["config"] == {"k": 1}
    seen = []

    def resume(dst):
        seen.append(sorted(p.name for p in dst.iterdir()))
        (dst / "part2").write_text("done")

    stage.run("demo", out, {"k": 2}, {"src": src}, resume, overwrite=True, resumable=True)
    assert seen == [["part1"]] and sorted(p.name for p in out.iterdir()) == [stage.MARKER, "part1", "part2"]
