"""Property-based: corrupted and truncated raw files never cause a traceback, and every bad row
ends up in quarantine with a reason.

Valid logs of each vendor format come from the project's sample; hypothesis then inserts garbage
lines, cuts lines short, duplicates and deletes lines, truncates the file at any byte, and
gzips some. The ingest must finish with a report (a file may fail as a whole, with a message),
leave a consistent store, account for every non-blank line, and quarantine every garbage line.
"""

from __future__ import annotations

import gzip
import shutil

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mpvbench
from mpvbench.ingest.pipeline import ingest

pytestmark = pytest.mark.slow

#: sample files whose every line is one record (no header)
LINE_FORMATS = {
    "pf-mystrom/mystrom-2024-03.jsonl": "mystrom-json",
    "pf-shelly1/shelly-gen1-status.jsonl": "shelly-gen1",
    "ka-shelly2/shelly-gen2-switch.jsonl": "shelly-gen2",
    "pf-tasmota/tasmota-mqtt.log": "tasmota",
}
#: files with a header line
CSV_FORMATS = {
    "ka-mystrom/mystrom-log.csv": "mystrom-csv",
    "ka-ha/history.csv": "homeassistant",
}
GARBAGE = st.text(
    alphabet=st.sampled_from('abcxyz{}[]":,;-.0123456789 \tÄé€'), min_size=1, max_size=60
).filter(lambda s: any(c.isalpha() for c in s) and s.strip())


@pytest.fixture(scope="module")
def templates(tmp_path_factory):
    from mpvbench.sample import generate_sample

    base = tmp_path_factory.mktemp("templates")
    generate_sample(base / "raw", seed=5, days=7)
    out = {}
    for rel in {**LINE_FORMATS, **CSV_FORMATS}:
        path = base / "raw" / rel
        if path.exists():
            text = path.read_text()
        else:  # the sample gzips this one
            text = gzip.decompress(path.with_name(path.name + ".gz").read_bytes()).decode()
        out[rel] = text.splitlines()[:40]
    out["systems.toml"] = (base / "raw" / "systems.toml").read_text()
    return out


@st.composite
def corruption(draw):
    rel = draw(st.sampled_from(sorted({**LINE_FORMATS, **CSV_FORMATS})))
    ops = draw(
        st.lists(
            st.tuples(
                st.sampled_from(["garbage", "cut", "dup", "delete", "blank"]),
                st.integers(0, 60),
                GARBAGE,
            ),
            min_size=1,
            max_size=6,
        )
    )
    truncate = draw(st.one_of(st.none(), st.floats(0.0, 1.0)))
    gz = draw(st.booleans())
    return rel, ops, truncate, gz


def _apply(lines, ops, has_header):
    """Mutate a list of lines; return the lines and a parallel list of 'garbage' marks."""
    lines = list(lines)
    marks = [False] * len(lines)
    lo = 1 if has_header else 0
    for op, pos, text in ops:
        i = lo + pos % max(1, len(lines) - lo + 1)
        if op == "garbage":
            lines.insert(i, text)
            marks.insert(i, True)
        elif op == "blank":
            lines.insert(i, "")
            marks.insert(i, False)
        elif i < len(lines):
            if op == "cut" and len(lines[i]) > 2:
                lines[i] = lines[i][: max(1, pos % len(lines[i]))]
                marks[i] = False  # a cut line may still parse (e.g. a shorter number)
            elif op == "dup":
                lines.insert(i, lines[i])
                marks.insert(i, marks[i])
            elif op == "delete" and len(lines) > lo + 1:
                del lines[i]
                del marks[i]
    return lines, marks


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(case=corruption())
def test_corrupted_files_never_raise_and_bad_rows_are_quarantined(templates, tmp_path, case):
    rel, ops, truncate, gz = case
    has_header = rel in CSV_FORMATS
    lines, marks = _apply(templates[rel], ops, has_header)
    text = "\n".join(lines) + "\n"
    data = text.encode("utf-8")
    if truncate is not None:
        data = data[: int(len(data) * truncate)]
    root = tmp_path / "raw"
    shutil.rmtree(root, ignore_errors=True)
    shutil.rmtree(tmp_path / "store", ignore_errors=True)
    (root / rel).parent.mkdir(parents=True)
    (root / "systems.toml").write_text(templates["systems.toml"])
    target = root / rel
    if gz:
        target = target.with_name(target.name + ".gz")
        target.write_bytes(gzip.compress(data, mtime=0))
    else:
        target.write_bytes(data)

    report = ingest(root, store=tmp_path / "store", progress=False)  # must not raise

    store = mpvbench.open_store(tmp_path / "store")
    assert store.check() == []
    (file_report,) = [f for f in report.files if f.path.startswith(rel.split("/")[0])]
    if file_report.status == "failed":
        assert file_report.message
        return
    assert file_report.status == "ingested"
    q = store.quarantine()
    assert (q.reason.str.len() > 0).all()
    kept = data.decode("utf-8", errors="replace").split("\n")
    non_blank = sum(1 for line in kept if line.rstrip("\r") != "")
    # a cut last line of a freshly written file is held back (not read): it may still grow
    # (a gzip stream is complete by construction: its last line is read)
    held = 1 if not gz and kept and kept[-1].rstrip("\r") != "" else 0
    if not has_header:
        assert file_report.rows_read == non_blank - held
        # every garbage line that survived the truncation is in quarantine, by its line number
        complete = len(kept) - 1  # the last piece may be cut by the truncation
        quarantined = set(q.source_row)
        for number, (line, garbage) in enumerate(zip(kept, marks), start=1):
            if garbage and number < complete and line == lines[number - 1]:
                assert number in quarantined, (number, line)
    else:
        assert file_report.rows_read <= max(0, non_blank - 1)
