"""The documents' tables are what ``python -m swarmtrack_eval doctables`` writes from the committed results files."""

import shutil

import pytest

from swarmtrack_eval import doctables
from swarmtrack_eval.cli import main


def test_committed_tables_are_current(capsys):
    """Every marked table of README.md, docs/, training/README.md and results/monocular.md equals its render."""
    assert doctables.stale_sections() == []
    assert main(["doctables", "--check"]) == 0


def _copy(tmp_path):
    """The documents and results files the sections read, copied under tmp_path."""
    files = {s.doc for s in doctables.SECTIONS} | {"results/results.json", "results/seeds/results.json",
                                                  "results/classical/results.json", "results/detector.json",
                                                  "results/monocular.json"}
    for rel in files:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(doctables.ROOT / rel, tmp_path / rel)
    return tmp_path


@pytest.mark.parametrize("doc, old, new, section", [
    ("README.md", "| 10 | ONNX, 3 seeds | 1.8 ± 0.2 cm", "| 10 | ONNX, 3 seeds | 1.7 ± 0.2 cm", "readme-accuracy"),
    ("training/README.md", "| V_DRONE_094 | test | 107 | 107 | 0.72", "| V_DRONE_094 | test | 107 | 107 | 0.79",
     "training-detector-videos"),
    ("docs/evaluation.md", "gate 0.3 m", "gate 0.4 m", "results"),
])
def test_an_edited_table_fails_the_check(tmp_path, capsys, doc, old, new, section):
    root = _copy(tmp_path)
    text = (root / doc).read_text()
    assert old in text
    (root / doc).write_text(text.replace(old, new, 1))
    assert f"{doc}: {section}" in doctables.stale_sections(root)
    assert doctables.main(check=True, root=root) == 1
    assert f"{doc}: {section}" in capsys.readouterr().err
    doctables.write_documents(root)  # writing puts the table back
    assert doctables.stale_sections(root) == []
    assert (root / doc).read_text() == text


def test_a_changed_results_file_fails_the_check(tmp_path):
    """A table follows its results file: a new detector.json makes both READMEs' detector tables stale."""
    root = _copy(tmp_path)
    path = root / "results/detector.json"
    path.write_text(path.read_text().replace('"ap30": 0.932,', '"ap30": 0.951,', 1))
    stale = doctables.stale_sections(root)
    assert "README.md: readme-detector" in stale and "training/README.md: training-detector" in stale


def test_missing_markers_are_an_error(tmp_path):
    root = _copy(tmp_path)
    (root / "training/README.md").write_text("no tables here\n")
    with pytest.raises(ValueError, match="training-detector"):
        doctables.stale_sections(root)
