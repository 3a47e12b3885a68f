"""The README's Python example runs as written, after the README's first command (`demo`,
which writes demo_out/source.obj, target.obj and gt.txt)."""

import os
import re

from conftest import REPO


def readme_example():
    text = (REPO / "README.md").read_text()
    section = text.split("## Python", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_example_runs_as_written(cli, tmp_path, capsys, monkeypatch):
    done = cli("demo", "--out", tmp_path / "demo_out", "--quiet")
    assert done.returncode == 0, done.stderr
    monkeypatch.chdir(tmp_path)
    exec(compile(readme_example(), "README.md", "exec"), {})
    printed = capsys.readouterr().out
    mean = float(re.search(r"mean error ([0-9.]+)", printed).group(1))
    # The demo prints about 1 for this pair; the example runs the same plan on it.
    assert 0 < mean < 3, printed
    demo = (tmp_path / "demo_out" / "report.json").read_text()
    assert os.path.isfile("registered.obj")
    for f in ["registered.obj", "correspondence.txt", "target_to_source.txt", "report.json", "preview.png"]:
        assert (tmp_path / "py_out" / f).is_file(), f
    assert "geodesic_error_x100" in demo
