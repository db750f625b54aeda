"""The scheduler of `escher reproduce --jobs N`, without any stack: order, slots, ports,
and what a failure or an interrupt does to the runs in flight."""

from __future__ import annotations

import threading

import pytest

from escher.services.experiment import jobs as jobs_module
from escher.services.experiment.jobs import Job, Schedule


class Runs:
    """Fake runs that record when they start and end, and how many run at once."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.events: list[str] = []
        self.ports: dict[str, int] = {}
        self.now = 0
        self.most = 0

    def job(self, key: str, cost: float = 1.0, after: str | None = None,
            body=lambda: None) -> Job:  # noqa: ANN001
        def start(port: int) -> None:
            with self.lock:
                self.now += 1
                self.most = max(self.most, self.now)
                self.events.append(f"start {key}")
                self.ports[key] = port
            try:
                body()
            finally:
                with self.lock:
                    self.now -= 1
                    self.events.append(f"end {key}")

        return Job(key, f"run {key}", cost, start, after)


def test_one_slot_runs_the_plan_in_its_own_order_one_at_a_time():
    runs = Runs()
    jobs = [runs.job("a"), runs.job("b", cost=9), runs.job("c", after="a"), runs.job("d")]
    Schedule(jobs, slots=1, port=7000).run()
    assert runs.events == ["start a", "end a", "start b", "end b", "start c", "end c", "start d", "end d"]
    assert set(runs.ports.values()) == {7000} and runs.most == 1


def test_slots_run_side_by_side_each_run_after_the_one_it_resumes_on_ports_of_their_own():
    runs = Runs()
    gate = threading.Barrier(2, timeout=10)  # the first two must be running together to pass
    jobs = [runs.job("train", cost=100, body=gate.wait), runs.job("x", cost=1, body=gate.wait),
            runs.job("recall", cost=30, after="train"), runs.job("none", cost=30, after="train"),
            runs.job("y", cost=1)]
    seen = []
    schedule = Schedule(jobs, slots=2, on_start=lambda done, label: seen.append(label))
    schedule.run()
    assert runs.most == 2 and schedule.done == 5 and schedule.running == []
    for key in ("recall", "none"):
        assert runs.events.index("end train") < runs.events.index(f"start {key}")
    # The longest chain first: the training run and the two that wait for it.
    assert seen[0] == "run train"
    assert len(set(runs.ports.values())) >= 2


def test_a_failed_run_stops_the_runs_in_flight_and_its_error_goes_on(monkeypatch):
    runs = Runs()
    stopped = threading.Event()
    monkeypatch.setattr(jobs_module.harness, "stop_all", stopped.set)

    def fail() -> None:
        raise RuntimeError("run b failed")

    def until_stopped() -> None:
        assert stopped.wait(10), "the run in flight was never stopped"

    jobs = [runs.job("a", cost=5, body=until_stopped), runs.job("b", cost=4, body=fail), runs.job("c")]
    schedule = Schedule(jobs, slots=2, port=7100)
    with pytest.raises(RuntimeError, match="run b failed"):
        schedule.run()
    assert "end a" in runs.events and "start c" not in runs.events  # nothing starts after a failure
    assert "run b" in schedule.running and schedule.done == 0


def test_a_plan_that_waits_for_a_run_it_does_not_have_is_refused():
    runs = Runs()
    with pytest.raises(ValueError, match="not planned"):
        Schedule([runs.job("a", after="z")])
    with pytest.raises(ValueError, match="at least 1"):
        Schedule([runs.job("a")], slots=0)
