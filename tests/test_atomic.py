import os
import stat

from studio.atomic import write_text_atomic


def test_writes_whole_file_with_ordinary_permissions(tmp_path):
    target = write_text_atomic(tmp_path / "sub" / "a.json", '{"x": 1}')
    assert target.read_text() == '{"x": 1}'
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~mask
    os.chmod(target, 0o640)
    write_text_atomic(target, "2")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640  # a rewrite keeps the file's mode
    assert target.read_text() == "2"
    assert [p.name for p in target.parent.iterdir()] == ["a.json"]  # no temporary file left
