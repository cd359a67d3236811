import errno

import pytest

import llha_cli.atomic as atomic
from llha_cli.atomic import atomic_write_text


@pytest.mark.parametrize(
    "error", [OSError(errno.ENOSPC, "No space left on device"), OSError("quota exceeded")], ids=["errno", "bare"]
)
def test_a_failed_write_names_the_file_and_keeps_the_old_one(tmp_path, monkeypatch, error):
    out = tmp_path / "result.json"
    out.write_text("old")

    def failing_replace(src, dst):
        raise error

    monkeypatch.setattr(atomic.os, "replace", failing_replace)
    with pytest.raises(OSError) as info:
        atomic_write_text(out, "new")
    assert str(info.value).startswith(f"{out}: cannot write (")  # one line naming the file
    assert info.value.errno == error.errno and info.value.strerror == error.strerror
    assert out.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # no temp file left
