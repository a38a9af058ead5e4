"""A script that builds with worker processes but has no ``if __name__ == "__main__":`` gets a
one-line error naming it before any work (spawned workers run the main script again)."""

from __future__ import annotations

import multiprocessing as mp
import subprocess
import sys
import textwrap

import pytest

from mkdata.dataset.executors import _has_main_guard, check_main_guard
from mkdata.errors import ConfigError

from .conftest import TINY, make_source


@pytest.mark.parametrize(
    "source, guarded",
    [
        ("import x\nif __name__ == '__main__':\n    x.build()\n", True),
        ("if '__main__' == __name__:\n    pass\n", True),
        ("import x\nx.build()\n", False),
        ("def main():\n    if __name__ == '__main__':\n        pass\nmain()\n", False),
        ("if __name__ == 'other':\n    pass\n", False),
    ],
)
def test_main_guard_is_found_at_module_level_only(source, guarded):
    assert _has_main_guard(source) is guarded


def test_a_worker_re_running_the_script_refuses(monkeypatch):
    monkeypatch.setattr(mp.current_process(), "_inheriting", True, raising=False)
    with pytest.raises(ConfigError, match="__main__"):
        check_main_guard()


def test_unguarded_script_fails_in_one_line_before_any_work(tmp_path, portraits):
    src = make_source(tmp_path / "src", portraits, extras=False)
    dataset = tmp_path / "ds"
    script = tmp_path / "build_it.py"
    call = f"build_dataset({str(src)!r}, {str(dataset)!r}, pipeline={TINY!r}, workers=2)"
    script.write_text(f"from mkdata.dataset import build_dataset\n{call}\n")
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 1
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith(f"mkdata.errors.ConfigError: {script}: a script that builds"), last
    assert not dataset.exists()
    # the same call under the guard builds
    script.write_text(
        "from mkdata.dataset import build_dataset\n"
        + "if __name__ == '__main__':\n"
        + textwrap.indent(call.replace("workers=2", "workers=1, limit=1"), "    ")
        + "\n"
    )
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert (dataset / "catalog").exists()
