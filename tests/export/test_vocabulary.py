"""The vocabulary an export bakes in: a user's file, checked line by line, or LVIS by default."""

import pytest

from oval.export.vocabulary import VocabularyError, read_vocabulary, vocabulary
from tests.reference_models import need_export_extra


def test_a_vocabulary_file_is_one_class_per_line(tmp_path):
    path = tmp_path / "vocab.txt"
    path.write_text("# indoor objects\nchair\n\n  coffee   table \nlamp\n")
    assert read_vocabulary(path) == ["chair", "coffee table", "lamp"]


@pytest.mark.parametrize(
    ("text", "message"),
    [("chair\nlamp\nchair\n", "vocab.txt:3: 'chair' repeats line 1"), ("# nothing\n\n", "no class names")],
)
def test_a_bad_vocabulary_names_the_file_and_line(tmp_path, text, message):
    path = tmp_path / "vocab.txt"
    path.write_text(text)
    with pytest.raises(VocabularyError, match=message):
        read_vocabulary(path)


def test_a_missing_or_binary_vocabulary_is_a_clear_error(tmp_path):
    with pytest.raises(VocabularyError, match="cannot read the vocabulary"):
        read_vocabulary(tmp_path / "absent.txt")
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00chair")
    with pytest.raises(VocabularyError, match="not UTF-8"):
        read_vocabulary(tmp_path / "bin.txt")


def test_the_default_is_lvis_with_unique_names():
    need_export_extra()
    names = vocabulary(None)
    assert len(names) == 1203 and len(set(names)) == 1203
    assert names[:2] == ["aerosol can", "air conditioner"]
    assert "bow weapon" in names and "bow decorative ribbons" in names  # both 'bow/...' kept apart
    assert vocabulary("lvis") == names


def test_importing_ultralytics_leaves_the_process_alone():
    """ultralytics patches PIL.Image.open, OpenCV's threads and numpy's print options on import; the export
    puts them back, so a process that exports and labels decodes images as labeling alone does."""
    import subprocess
    import sys

    need_export_extra()
    code = (
        "import cv2, numpy as np\nfrom PIL import Image\n"
        "before = (Image.open, np.get_printoptions(), cv2.getNumThreads())\n"
        "from oval.export._ultralytics import ultralytics\nultralytics()\n"
        "assert Image.open is before[0] and np.get_printoptions() == before[1] and cv2.getNumThreads() == before[2]\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
