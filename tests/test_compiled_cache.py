"""Where numba caches the kernels, and the notice on a first (compiling) run."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import ROOT
from model import compiled


def test_the_cache_is_numba_cache_dir_else_the_user_cache(monkeypatch, tmp_path) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert compiled.cache_dir() == tmp_path / "mine"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compiled.cache_dir() == tmp_path / "xdg" / "formation-lab"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compiled.cache_dir() == Path.home() / ".cache" / "formation-lab"


def test_numba_is_pointed_at_the_cache_before_it_is_imported(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", "import model.compiled, numba; "
                          "print(numba.config.CACHE_DIR)"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == str(tmp_path / "formation-lab")


def test_the_compiling_notice_is_printed_until_the_kernels_are_cached(monkeypatch, tmp_path,
                                                                       capsys) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    source = tmp_path / "kernel.py"
    source.write_text("x = 1\n")
    with compiled.compiling_notice([source]):
        pass
    assert compiled.COMPILING_MESSAGE in capsys.readouterr().err
    with compiled.compiling_notice([source]):
        pass
    assert capsys.readouterr().err == ""
    source.write_text("x = 2\n")            # an edited kernel is compiled again
    try:
        with compiled.compiling_notice([source]):
            raise RuntimeError("compilation failed")
    except RuntimeError:
        pass
    assert compiled.COMPILING_MESSAGE in capsys.readouterr().err
    with compiled.compiling_notice([source]):   # a failed compile left no mark
        pass
    assert compiled.COMPILING_MESSAGE in capsys.readouterr().err
