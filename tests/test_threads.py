"""`fleet sim` on several threads (`engine.threads`): the same run as on one, bit for bit, and how
many threads it takes by default."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from conftest import CONFIGS
from engine import threads as engine_threads
from engine.kernel_records import Carry
from engine.metrics import compute_metrics, contact_events
from engine.runner import simulate
from engine.threads import ROBOTS_PER_THREAD, SlicedStep, threads_for
from model import compiled
from orchestrator.cli import main
from protocol.scenario.generators import GeneratorSpec, generate
from protocol.scenario.loading import load_scenario
from protocol.scenario.parse import parse_scenario

LOSS_AND_KILL = ["faults=[{model: loss, probability: 0.3, kinds: [state, cmd, sense], start: 1, "
                 "stop: 4}]", "process_events=[{action: kill, robot: r2, at: 2}, "
                 "{action: restart, robot: r2, at: 3}]", "on_robot_loss.action=continue",
                 "duration=6"]


def _grid(robots: int, duration: float):
    """A generated grid formation past columns: neighbours and nearest robots across slices."""
    return parse_scenario(generate(GeneratorSpec("grid", robots, obstacles=3, duration=duration,
                                                 seed=1)))


@pytest.mark.parametrize("scenario, every", [
    (lambda: _grid(60, 4.0), 1),                                  # a calm run: one call a step
    (lambda: _grid(60, 4.0), 7),                                  # thinned, running metrics
    (lambda: load_scenario(CONFIGS / "paper-5-polygons.yaml", ["duration=10"]), 1),  # scans
    # the rows (metrics, collisions) taken beside the stepping, in the other half of the rows
    (lambda: load_scenario(CONFIGS / "paper-5-polygons.yaml", ["sensing.mode=ideal"]), 7),
    (lambda: load_scenario(CONFIGS / "paper-10-agents.yaml",
                           ["duration=2", "controller.neighbour_velocity=exact"]), 1),
    (lambda: load_scenario(CONFIGS / "paper-4-agents.yaml", LOSS_AND_KILL), 1),  # faults
], ids=["grid-60", "grid-60-every-7", "paper-5-range-finder", "paper-5-every-7",
        "paper-10-exact", "paper-4-loss-kill"])
def test_a_run_on_threads_is_the_one_thread_run_bit_for_bit(scenario, every) -> None:
    s = scenario()
    # the threshold forced down: 2 robots a thread make this small fleet a threaded one
    threads = threads_for(len(s.robots), cores=2, robots_per_thread=2)
    assert threads == 2
    alone, threaded = (simulate(s, record_every=every, threads=count) for count in (1, threads))
    arrays = alone.arrays()
    for key, array in threaded.arrays().items():
        assert array.tobytes() == arrays[key].tobytes(), key
    metrics = compute_metrics(s, threaded.arrays(), 1.0, threaded.running)
    assert metrics == compute_metrics(s, arrays, 1.0, alone.running)
    if "polygons" in s.name and every > 1:
        assert metrics["collisions"] >= 3
    assert np.ptp(arrays["pose"][:, :, 0]) > 0      # something moved: a run worth comparing
    if s.controller.neighbour_velocity == "exact":
        assert arrays["exact_rounds"].max() > 1     # the rounds' meeting points were taken


def test_slices_of_any_size_give_the_same_run() -> None:
    """3 threads over 4 robots: slices of 1 and 2 robots, the leader alone in one."""
    s = load_scenario(CONFIGS / "paper-4-agents.yaml", ["duration=5"])
    alone = simulate(s).arrays()
    for threads in (3, 4, 9):               # 9: no more threads than robots
        assert simulate(s, threads=threads).arrays()["pose"].tobytes() == \
            alone["pose"].tobytes(), threads


@pytest.mark.parametrize("threads, slice_robots", [(2, 1), (3, 7), (2, 61)])
def test_the_threads_many_steps_kernel_gives_the_same_run_for_any_slices(
        monkeypatch, threads, slice_robots) -> None:
    """The calm run's steps taken by every thread inside one compiled call (`shared_steps`):
    slices of one robot (the most hand-outs and meetings), of 7 on 3 threads (a slice across
    rows of the grid, the threads' shares uneven), one slice for all (the others only meet)."""
    monkeypatch.setattr(engine_threads, "SHARED_SLICE_ROBOTS", slice_robots)
    s = _grid(60, 3.0)
    for every in (1, 4):
        alone, threaded = (simulate(s, record_every=every, threads=count).arrays()
                           for count in (1, threads))
        for key, array in threaded.items():
            assert array.tobytes() == alone[key].tobytes(), (every, key)


def _count_slices(state, taken, robots, thread):
    """Each round (a row of `taken`), every slice handed out marks its robots once; after the
    round's meeting each of them must have been marked once (what a meeting promises), while
    the faster threads already mark the next round's row. -1 if not."""
    for round_ in range(taken.shape[0]):
        ticket = round_ % 2
        first, end = compiled.next_slice(state, ticket, robots, thread)
        while first < end:
            for i in range(first, end):
                taken[round_, i] += 1
            first, end = compiled.next_slice(state, ticket, robots, thread)
        if not compiled.meet(state, ticket):
            return -2
        for i in range(robots):
            if taken[round_, i] != 1:
                return -1
    return 0


_count_slices = compiled.jit(_count_slices, nogil=True)


def test_threads_meeting_in_compiled_code_each_take_every_slice_once_a_round() -> None:
    robots, rounds, count = 103, 300, 3
    state = compiled.meeting_state(count, 5)
    taken = np.zeros((rounds, robots), dtype=np.int64)
    _count_slices(compiled.meeting_state(1, 5), np.zeros((1, robots), dtype=np.int64), robots, 0)
    results: list[int] = []
    workers = [threading.Thread(target=lambda thread=thread: results.append(
        _count_slices(state, taken, robots, thread)), daemon=True) for thread in range(count)]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=60)
    state[compiled.MEET_ABORT] = 1             # a thread left behind gives up
    assert not any(worker.is_alive() for worker in workers)
    assert results == [0] * count
    assert (taken == 1).all()
    assert state[compiled.MEET_ROUND] == rounds and state[compiled.MEET_COUNT] == 0


def test_a_stepping_thread_that_fails_releases_the_others_and_its_error_is_raised() -> None:
    """One thread's call raises while the other waits at the step's meeting: the waiting one
    gives up (`MEET_ABORT`), and the error comes out of `calm_steps`, no thread left behind."""
    def kernel(*args):
        shared, first, end = args[6], args[7], args[8]
        if end <= first:
            return True
        if threading.current_thread().name.startswith("fleet-step"):
            return compiled.meet(shared[-1], 0)     # waits for a thread that never comes
        raise ZeroDivisionError("a law divided by zero")

    robots = 8
    step = _sliced_without_kernels(robots)
    carry = Carry(np.zeros((robots, 3)), np.zeros((robots, 2)), np.zeros(robots))
    rows = (None, None, None, np.zeros((1, robots, 2)))
    errors: list[BaseException] = []

    def steps() -> None:
        try:
            step.calm_steps(kernel, (None, None, None, None, rows), carry, 0, 1, 0)
        except ZeroDivisionError as error:
            errors.append(error)

    caller = threading.Thread(target=steps, daemon=True)
    caller.start()
    caller.join(timeout=30)
    assert not caller.is_alive()
    assert [str(error) for error in errors] == ["a law divided by zero"]
    assert step.shared.meeting[compiled.MEET_ABORT] == 1
    step.close()


def test_a_failed_take_of_the_rows_beside_the_stepping_is_raised_once_the_takes_end(
        monkeypatch) -> None:
    """A thinned calm run on threads takes each chunk's rows on a thread beside the stepping:
    the third take raises, and that error comes out of `simulate`, no take left running, after
    the takes before it (in order, each once)."""
    import engine.runner as runner
    taken: list[int] = []
    add_rows = runner._add_rows

    def failing(running, dt, first, end, buffers, reference):
        if len(taken) == 2:
            raise ZeroDivisionError("a metric divided by zero")
        taken.append(first)
        add_rows(running, dt, first, end, buffers, reference)

    monkeypatch.setattr(runner, "_add_rows", failing)
    with pytest.raises(ZeroDivisionError, match="a metric divided by zero"):
        simulate(_grid(60, 3.0), record_every=5, threads=2)
    assert taken == [0, 5]
    assert not [thread for thread in threading.enumerate() if thread.name.startswith("rows")]


def _sliced_without_kernels(robots: int) -> SlicedStep:
    class NoKernels:
        @staticmethod
        def grid(alpha, sigma):
            return ()
    return SlicedStep(NoKernels(), robots, 2)


def test_threads_are_used_past_the_threshold_as_far_as_the_cores_go() -> None:
    assert threads_for(2 * ROBOTS_PER_THREAD - 1, cores=2) == 1
    assert threads_for(2 * ROBOTS_PER_THREAD, cores=2) == 2
    assert threads_for(100 * ROBOTS_PER_THREAD, cores=2) == 2
    assert threads_for(100 * ROBOTS_PER_THREAD, cores=1) == 1
    assert threads_for(3 * ROBOTS_PER_THREAD, cores=8) == 3
    assert threads_for(0, cores=2) == 1
    assert threads_for(50, cores=4, robots_per_thread=10) == 4


def test_fleet_sim_refuses_fewer_than_one_thread_in_one_line(capsys, tmp_path) -> None:
    code = main(["sim", str(CONFIGS / "paper-4-agents.yaml"), "--threads", "0", "--out",
                 str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().splitlines() == [err.strip()] and "--threads: must be at least 1" in err
    assert not (tmp_path / "run").exists()


def test_collisions_counted_on_threads_are_the_same_events() -> None:
    """`contact_events` in pieces of the steps, one a thread: the same events, also of a piece
    that continues a run (its row 0 only the step before)."""
    s = load_scenario(CONFIGS / "paper-5-polygons.yaml", ["sensing.mode=ideal"])
    pose = simulate(s).arrays()["pose"]
    for continues in (False, True):
        alone = contact_events(s, pose, continues)
        assert len(alone) >= 3 and len(set(alone[:, 0])) >= 2     # at several steps
        for threads in (2, 3, len(pose) // 2 + 5):
            assert contact_events(s, pose, continues, threads).tobytes() == alone.tobytes()
        assert contact_events(s, pose[:3], continues, 8).tobytes() == \
            contact_events(s, pose[:3], continues).tobytes()
