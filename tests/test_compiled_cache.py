"""Where numba caches the kernels, and the notice on a first (compiling) run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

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


THREADED_RUN = """
import sys
import numpy as np
from engine.runner import simulate
from protocol.scenario.loading import load_scenario
s = load_scenario("configs/paper-4-agents.yaml", ["duration=1"])
np.save(sys.argv[1], simulate(s, threads=2).arrays()["pose"])
"""
"""`fleet sim`'s engine on 2 threads, the run's poses saved to argv[1]. The engine, not the whole
command: the metrics' kernels, which no thread runs, would add a third to each compile."""


def test_two_cold_compiles_into_one_cache_at_once_then_a_load_all_run_threaded(tmp_path
                                                                              ) -> None:
    """The dangerous case of numba's disk cache: two processes compiling the kernels into the
    same empty cache at once (after that, a process loading numba's cached parallel kernels
    crashed: numba issue #4807), each stepping a fleet on 2 threads, then one loading what
    they left. All three exit 0 with the same trajectory."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}

    def threaded_run(name: str) -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-c", THREADED_RUN, str(tmp_path / name)],
                                cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)

    runs = [threaded_run("first.npy"), threaded_run("second.npy")]
    try:
        cold = [run.communicate(timeout=300) for run in runs]
        runs.append(threaded_run("loaded.npy"))
        warm = runs[-1].communicate(timeout=120)
    finally:
        for run in runs:
            if run.poll() is None:
                os.killpg(run.pid, signal.SIGKILL)
                run.wait()
    assert [run.returncode for run in runs] == [0, 0, 0], [err for _, err in (*cold, warm)]
    assert all(compiled.COMPILING_MESSAGE in err for _, err in cold)     # both compiled
    assert compiled.COMPILING_MESSAGE not in warm[1]
    first, second, loaded = (np.load(tmp_path / f"{name}.npy")
                             for name in ("first", "second", "loaded"))
    assert len(first) == 40 and np.ptp(first[:, :, 0]) > 0
    assert first.tobytes() == second.tobytes() == loaded.tobytes()


AHEAD_OF_A_REALTIME_END = """
from engine.metrics import load_kernels
from model import compiled
from protocol.scenario.loading import load_scenario
print(load_kernels(load_scenario("configs/paper-4-agents.yaml"), only_if_cached=True),
      len(compiled.contact_onsets.signatures))
"""


def test_the_metrics_kernels_are_loaded_ahead_only_once_they_have_been_compiled(
        tmp_path, monkeypatch) -> None:
    """A realtime run loads the metrics' kernels while it goes only if they are in the cache
    (`load_kernels(only_if_cached=True)`): on an empty cache nothing is compiled; counting a
    trajectory's collisions leaves the mark that lets the next process load them."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    ahead = subprocess.run([sys.executable, "-c", AHEAD_OF_A_REALTIME_END], cwd=ROOT, env=env,
                           capture_output=True, text=True, timeout=120, check=True)
    assert ahead.stdout.split() == ["False", "0"]   # not loaded, nothing compiled

    from engine.metrics import count_collisions, load_kernels
    from protocol.scenario.loading import load_scenario
    mark = tmp_path / "contact-kernels.cached"
    monkeypatch.setattr(compiled, "contact_kernels_mark", lambda: mark)
    s = load_scenario(ROOT / "configs" / "paper-4-agents.yaml")
    assert not load_kernels(s, only_if_cached=True)
    assert count_collisions(s, np.zeros((3, 4, 3))) == 6    # every pair touches at once
    assert mark.exists()
    assert load_kernels(s, only_if_cached=True)
