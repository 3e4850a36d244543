"""`streamprim train`, `evaluate` and `classify` on a small corpus, through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from streamprim.cli import main
from streamprim.corpus import generate
from streamprim.messages import SegmentMessage
from streamprim.primitives.model import PrimitiveModel

SCHEMA = json.loads(
    (Path(__file__).parents[1] / "docs" / "schema" / "segment.schema.json").read_text()
)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("corpus")
    generate(out, subjects=2, stimuli=6, seed=1)
    return out


@pytest.fixture(scope="module")
def model(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("model") / "m.npz"
    rc = main(
        [
            "train",
            str(corpus),
            "-o",
            str(out),
            "--components",
            "8",
            "--clusters",
            "6",
            "--hold-out",
            "0.25",
            "--jobs",
            "1",
        ]
    )
    assert rc == 0
    return out


def test_train_is_deterministic_to_the_byte_whatever_the_workers(
    corpus: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    again = tmp_path / "again.npz"
    rc = main(
        [
            "train",
            str(corpus),
            "-o",
            str(again),
            "--components",
            "8",
            "--clusters",
            "6",
            "--hold-out",
            "0.25",
            "--jobs",
            "2",
        ]
    )
    assert rc == 0
    assert again.read_bytes() == model.read_bytes()
    out = capsys.readouterr().out
    m = PrimitiveModel.load(again)
    assert m.model_id in out
    assert "segments from 9 recordings (3 held out)" in out
    assert m.settings.segmenter == "seg2"
    assert m.settings.threshold_rule == "calibrate"  # a corpus knows its repetitions
    assert len(m.training_set["names"]) == 9


def test_train_refuses_more_clusters_than_segments(
    corpus: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = sorted(corpus.glob("s01-m0[12].csv"))
    rc = main(
        ["train", *map(str, rec), "-o", str(tmp_path / "x.npz"), "--clusters", "100", "--jobs", "1"]
    )
    assert rc == 1
    assert "exceeds the number of training segments" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()


def test_evaluate_json_has_the_medians_of_test_and_train(
    corpus: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(
        [
            "evaluate",
            str(model),
            "--test",
            str(corpus),
            "--held-out",
            "--json",
            "--report",
            str(tmp_path / "rep"),
            "--no-extras",
            "--jobs",
            "1",
        ]
    )
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    for part in ("test", "train"):
        assert r[part]["segments"] > 0
        assert r[part]["median_rms_deg"] > r[part]["projection_median_rms_deg"] > 0
    assert r["test"]["recordings"] == 3
    assert r["tables"]["seg1"]["table1"]
    assert r["tables"]["seg2"]["table1"]
    assert (tmp_path / "rep" / "index.html").is_file()
    assert (tmp_path / "rep" / "fig11_histograms.png").is_file()


def test_evaluate_plain_prints_the_three_tables(
    corpus: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    test = sorted(corpus.glob("s02-m0?.csv"))
    names = set(PrimitiveModel.load(model).training_set["names"])
    unseen = [p for p in test if p.name[:-4] not in names]
    rc = main(["evaluate", str(model), "--test", *map(str, unseen), "--no-extras", "--jobs", "1"])
    assert rc == 0
    out = capsys.readouterr().out
    for needle in ("Table 1.", "Table 2.", "Table 3.", "median RMS error", "(paper: 22.27)"):
        assert needle in out
    # without --train: the tables stored in the model file, SEG-2 only
    assert "training set (model file" in out


def test_classify_prints_one_line_per_segment_and_json_lines_that_are_messages(
    corpus: Path, model: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = corpus / "s01-m03.csv"
    assert main(["classify", str(rec), "--model", str(model), "--json"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines
    msgs = []
    for i, line in enumerate(lines):
        d = json.loads(line)
        jsonschema.validate(d, SCHEMA)
        msg = SegmentMessage.from_json(line)
        assert msg.seq == i
        assert msg.model == PrimitiveModel.load(model).model_id
        assert msg.published_at is None
        msgs.append(msg)
    assert main(["classify", str(rec), "--model", str(model)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[1].split() == [
        "seq",
        "t_start_s",
        "dur_s",
        "cluster",
        "distance",
        "known",
        "rms_deg",
    ]
    rows = table[2:]
    assert len(rows) == len(msgs)
    assert rows[0].split()[3] == str(msgs[0].cluster)


def test_classify_names_what_is_wrong(
    corpus: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad_model = tmp_path / "bad.npz"
    bad_model.write_bytes(model.read_bytes()[:-100])
    rec = corpus / "s01-m03.csv"
    assert main(["classify", str(rec), "--model", str(bad_model)]) == 1
    assert "bad.npz" in capsys.readouterr().err
    broken = tmp_path / "broken.csv"
    lines = rec.read_text().splitlines()
    head = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#")) + 1
    lines[head + 40] = "garbage,line"
    broken.write_text("\n".join(lines) + "\n")
    assert main(["classify", str(broken), "--model", str(model)]) == 1
    err = capsys.readouterr().err
    assert "broken.csv" in err
    assert f"line {head + 41}" in err
    assert main(["classify", str(broken), "--model", str(model), "--skip-bad"]) == 0


def test_classify_uses_the_shipped_model_by_default(
    corpus: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from streamprim.resources import model_path

    assert main(["classify", str(corpus / "s02-m04.csv")]) == 0
    out = capsys.readouterr().out
    assert PrimitiveModel.load(model_path()).model_id in out.splitlines()[0]
