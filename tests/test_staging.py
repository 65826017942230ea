"""sim.data.staging: files that replace their namesakes together, or not at all."""

import pytest

from sim.data.staging import StagedWrites


def test_a_folder_at_a_name_leaves_every_file_as_it_was(tmp_path):
    # A folder at dataset.json: the trials and the manifest were replaced, then the move
    # failed, and dataset.json.partial was left behind.
    (tmp_path / "a.txt").write_text("old a")
    (tmp_path / "b.txt").mkdir()
    with pytest.raises(IsADirectoryError, match="b.txt: is a folder"):
        with StagedWrites() as files:
            files.write(tmp_path / "a.txt", "new a")
            files.write(tmp_path / "b.txt", "new b")
    assert (tmp_path / "a.txt").read_text() == "old a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_links_are_replaced_never_written_through(tmp_path):
    # A link at the staged name (c.txt.partial) was written through: its target overwritten,
    # c.txt made a link to it. A user's own file of that name is left alone too.
    target = tmp_path / "model.npz"
    target.write_bytes(b"the model")
    (tmp_path / "c.txt.partial").symlink_to(target)
    (tmp_path / "d.txt").symlink_to(target)
    with StagedWrites() as files:
        files.write(tmp_path / "c.txt", "new c")
        files.write(tmp_path / "d.txt", "new d")
    assert target.read_bytes() == b"the model"
    assert (tmp_path / "c.txt").read_text() == "new c" and not (tmp_path / "c.txt").is_symlink()
    assert (tmp_path / "d.txt").read_text() == "new d" and not (tmp_path / "d.txt").is_symlink()
    assert (tmp_path / "c.txt.partial").is_symlink()
    assert not list(tmp_path.glob(".*.partial"))


def test_an_error_in_the_block_moves_nothing(tmp_path):
    (tmp_path / "a.txt").write_text("old a")
    with pytest.raises(ValueError):
        with StagedWrites() as files:
            files.write(tmp_path / "a.txt", "new a")
            raise ValueError("a bad value")
    assert (tmp_path / "a.txt").read_text() == "old a"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
