"""Files written whole or not at all (april.files)."""

from __future__ import annotations

import pytest

from april.files import write_text_whole, written_whole


def test_a_write_that_raises_leaves_the_old_file_and_no_temporary(tmp_path) -> None:
    path = tmp_path / "sub" / "key.json"
    write_text_whole(path, "old")
    with pytest.raises(RuntimeError), written_whole(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed mid-write")
    assert path.read_text() == "old"
    assert sorted(p.name for p in path.parent.iterdir()) == ["key.json"]
    with written_whole(path) as tmp:
        assert tmp != path and tmp.parent == path.parent
        tmp.write_text("new")
        assert path.read_text() == "old"  # in place only once the block ends
    assert path.read_text() == "new"
