"""render-views with hostile image names in --poses writes nothing outside --out."""

from pathlib import Path

from typer.testing import CliRunner

from nvsaug.cli import app
from nvsaug.dataset import Poses, read_dataset, write_poses_csv


def test_render_views_refuses_names_leaving_out(toy_field, tmp_path):
    ds, field = toy_field
    src = read_dataset(ds).poses
    work = tmp_path / "work"
    work.mkdir()
    absolute = tmp_path / "abs_escape.png"
    for bad in ("../escape.png", str(absolute), "images/../../escape.png"):
        names = ["000000.png", bad]
        p = write_poses_csv(tmp_path / "p.csv", Poses(names, [0, 1], src.positions[:2], src.quats[:2]))
        r = CliRunner().invoke(app, ["render-views", "--field", str(field), "--poses", str(p),
                                     "--out", str(work / "O"), "--width", "16", "--height", "12"])
        assert r.exit_code == 2, r.output
        assert len(r.output.strip().splitlines()) == 1 and "p.csv, row 2, column 'image'" in r.output
    written = sorted(str(q.relative_to(tmp_path)) for q in tmp_path.rglob("*") if q.name != "p.csv")
    assert written == ["work"] and not absolute.exists() and not Path("escape.png").exists()
    assert not (work / "O").exists()
