"""``make demo`` at small size: a second run is a no-op (stage markers), a changed input recomputes only
what depends on it."""

from pathlib import Path

import pytest

from nvsaug.demo import DemoConfig, main
from nvsaug.stage import MARKER

# min_trust 0: a 3-second field is not trusted anywhere, and this test is about the stage markers
SMALL = dict(seconds=6.0, field_minutes=0.05, views=4, size=32, fidelity_frames=2, fidelity_width=32, min_trust=0.0)
# what proves each stage finished: the stage marker (rewritten only by a new run: compared with its mtime),
# or for synth / ingest / recon (their own step caches) the file they write last (compared by content)
DONE = {"run": "run.json", "D1": "ingest_report.json", "recon": "alignment.json", "field": MARKER, "D4": MARKER,
        "train": MARKER, "qa": MARKER}


def _state(out: Path) -> dict[str, tuple[int, bytes]]:
    return {k: ((out / k / f).stat().st_mtime_ns if f == MARKER else 0, (out / k / f).read_bytes())
            for k, f in DONE.items()}


@pytest.mark.slow
def test_second_demo_is_a_no_op_and_a_change_recomputes_only_its_dependents(tmp_path):
    out = tmp_path / "demo"
    main(DemoConfig(**SMALL), out)
    first = _state(out)
    assert (out / "qa" / "report.html").is_file()
    main(DemoConfig(**SMALL), out)
    assert _state(out) == first  # nothing rewritten
    main(DemoConfig(**{**SMALL, "fidelity_frames": 1}), out)  # an input of the QA stage only changes
    third = _state(out)
    same = {k for k in DONE if third[k] == first[k]}
    assert same == {"run", "D1", "recon", "field", "D4", "train"}, same
    assert sorted(p.name for p in out.iterdir()) == sorted(DONE)  # no staging folders left behind
