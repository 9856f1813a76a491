"""service.admission: who is admitted, who waits (first come first served), who is refused at once and why."""

from __future__ import annotations

import anyio
import pytest

from service.admission import EPISODE_GAP_S, Admission, AdmissionConfig
from service.deadline import Deadline
from service.errors import OverloadedError


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def admission(**config: object) -> tuple[Admission, Clock, list[str]]:
    clock, shed = Clock(), []
    fields: dict[str, object] = {"max_inflight_requests": 2, "max_inflight_cost": 100, "max_queued_requests": 2}
    fields.update(config)
    return Admission(AdmissionConfig(**fields), clock, shed.append), clock, shed  # type: ignore[arg-type]


NO_DEADLINE = Deadline(None)


async def hold(a: Admission, cost: int, entered: list[int], release: anyio.Event, tag: int) -> None:
    async with a.admitted(cost, NO_DEADLINE):
        entered.append(tag)
        await release.wait()


async def settle() -> None:
    for _ in range(5):
        await anyio.sleep(0)


def test_admits_while_it_fits_and_queues_the_rest_first_come_first_served() -> None:
    a, _, shed = admission()

    async def main() -> None:
        entered: list[int] = []
        gates = [anyio.Event() for _ in range(4)]
        async with anyio.create_task_group() as tg:
            for i, cost in enumerate((40, 40, 30, 10)):
                tg.start_soon(hold, a, cost, entered, gates[i], i)
                await settle()
            assert entered == [0, 1]  # two at most in flight, though 30 and 10 would fit the cost
            assert (a.inflight, a.inflight_cost, a.queued, a.queued_cost) == (2, 80, 2, 40)
            gates[1].set()
            await settle()
            assert entered == [0, 1, 2]
            for g in gates:
                g.set()
        assert entered == [0, 1, 2, 3]
        assert (a.inflight, a.inflight_cost, a.queued, a.queued_cost) == (0, 0, 0, 0)

    anyio.run(main)
    assert shed == []


def test_a_full_queue_refuses_at_once_with_a_retry_after() -> None:
    a, _, shed = admission(max_queued_requests=1)

    async def main() -> None:
        gate, entered = anyio.Event(), []
        async with anyio.create_task_group() as tg:
            for i in range(3):
                tg.start_soon(hold, a, 50, entered, gate, i)
            await settle()
            with pytest.raises(OverloadedError, match="requests are waiting") as info:
                async with a.admitted(50, NO_DEADLINE):
                    pass
            assert info.value.retry_after_s is not None
            assert info.value.retry_after_s >= 1
            assert info.value.details["reason"] == "queue_full"
            gate.set()

    anyio.run(main)
    assert shed == ["queue_full"]


@pytest.mark.parametrize(
    ("throughput", "deadline_s", "refused"),
    [(10.0, 60.0, "estimated wait"), (1000.0, 0.01, "after its deadline"), (1000.0, 60.0, None)],
)
def test_a_request_that_cannot_be_answered_in_time_is_refused_at_arrival(
    throughput: float, deadline_s: float, refused: str | None
) -> None:
    # 100 in flight at `throughput` per second: a request of 50 waits 50/throughput s and is done after 150/throughput
    a, _, _ = admission(initial_throughput=throughput, max_queue_wait_s=1.0)

    async def main() -> None:
        gate, entered = anyio.Event(), []
        async with anyio.create_task_group() as tg:
            tg.start_soon(hold, a, 100, entered, gate, 0)
            await settle()
            if refused is None:
                tg.start_soon(hold, a, 50, entered, gate, 1)
                await settle()
                assert a.queued == 1
            else:
                with pytest.raises(OverloadedError, match=refused):
                    async with a.admitted(50, Deadline(deadline_s)):
                        pass
            gate.set()
        assert entered == ([0] if refused else [0, 1])

    anyio.run(main)


def test_a_waiter_that_gives_up_leaves_the_queue_and_the_next_moves_up() -> None:
    a, _, shed = admission()

    async def main() -> None:
        gate, entered = anyio.Event(), []
        impatient = anyio.CancelScope()

        async def leaves() -> None:
            with impatient:
                await hold(a, 60, entered, gate, 1)

        async with anyio.create_task_group() as tg:
            tg.start_soon(hold, a, 100, entered, gate, 0)
            await settle()
            tg.start_soon(leaves)
            await settle()
            tg.start_soon(hold, a, 10, entered, gate, 2)
            await settle()
            assert (a.queued, a.queued_cost) == (2, 70)
            impatient.cancel()
            await settle()
            assert (a.queued, a.queued_cost) == (1, 10)
            gate.set()
        assert entered == [0, 2]

    anyio.run(main)
    assert shed == []


def test_a_queued_request_is_refused_when_only_its_computing_time_is_left() -> None:
    a, _, shed = admission(initial_throughput=100.0)  # a cost of 10 takes 0.1 s

    async def main() -> None:
        gate, entered = anyio.Event(), []
        async with anyio.create_task_group() as tg:
            tg.start_soon(hold, a, 95, entered, gate, 0)
            await settle()
            with pytest.raises(OverloadedError, match="waited for admission"):
                async with a.admitted(10, Deadline(1.2)):  # done after 1.05 s by the estimate: it may wait
                    pass
            gate.set()

    anyio.run(main)
    assert shed == ["queue_timeout"]


def test_a_request_costing_more_than_the_capacity_runs_alone() -> None:
    a, _, _ = admission()
    assert a.clamp(10_000) == 100
    assert a.clamp(0) == 1

    async def main() -> None:
        async with a.admitted(10_000, NO_DEADLINE):
            assert (a.inflight, a.inflight_cost) == (1, 100)

    anyio.run(main)


def test_throughput_is_the_cost_completed_per_busy_second() -> None:
    a, clock, _ = admission(window_s=2.0, smoothing=0.5, initial_throughput=1.0)

    async def one(cost: int, busy_s: float) -> None:
        async with a.admitted(cost, NO_DEADLINE):
            clock.now += busy_s

    anyio.run(one, 50, 1.0)
    assert not a.measured  # 1 s of busy time: no sample yet
    clock.now += 30.0  # idle time does not count
    anyio.run(one, 50, 1.0)
    assert a.measured
    assert a.throughput == pytest.approx(50.0)  # 100 cost in 2 busy seconds
    anyio.run(one, 100, 1.0)
    anyio.run(one, 100, 1.0)
    assert a.throughput == pytest.approx(75.0)  # half the old estimate, half the new sample of 100 per second

    async def fails() -> None:
        async with a.admitted(100, NO_DEADLINE):
            clock.now += 1.5
            raise RuntimeError("failed")

    with pytest.raises(RuntimeError):
        anyio.run(fails)
    anyio.run(one, 10, 1.0)  # 2.5 s busy for 10 completed: the failure's time counts, not its cost
    assert a.throughput == pytest.approx(0.5 * 75.0 + 0.5 * 10 / 2.5)


def test_arrivals_count_before_their_bodies_are_read() -> None:
    a, _, shed = admission(initial_throughput=10.0, max_queue_wait_s=2.5)
    a._note_cost(60)  # the typical request
    first = a.arrive(NO_DEADLINE)
    second = a.arrive(NO_DEADLINE)  # would wait (60 + 60 - 100) / 10 = 2 s for the first
    with pytest.raises(OverloadedError, match="estimated wait"):
        a.arrive(NO_DEADLINE)
    assert (a.pending, a.pending_cost) == (2, 120)
    first.leave()
    first.leave()  # idempotent
    with second:
        assert (a.pending, a.pending_cost) == (1, 60)
    assert (a.pending, a.pending_cost) == (0, 0)
    assert shed == ["estimated_wait"]


def test_shedding_is_measured_in_episodes() -> None:
    a, clock, _ = admission(max_queued_requests=0, max_inflight_requests=1)

    async def refused() -> None:
        async with a.admitted(100, NO_DEADLINE), a.admitted(1, NO_DEADLINE):
            pass

    def shed_once() -> None:
        with pytest.raises(OverloadedError):
            anyio.run(refused)

    assert a.shedding_for_s() == 0.0
    shed_once()
    clock.now += 0.5
    shed_once()
    assert a.shedding_for_s() == pytest.approx(0.5)
    clock.now += EPISODE_GAP_S + 0.1
    assert a.shedding_for_s() == 0.0  # a pause ends the episode
    shed_once()
    assert a.shedding_for_s() == pytest.approx(0.0)


@pytest.mark.parametrize(
    "bad",
    [
        {"max_inflight_requests": 0},
        {"max_inflight_cost": 0},
        {"max_queued_requests": -1},
        {"initial_throughput": 0.0},
        {"max_queue_wait_s": -1.0},
    ],
)
def test_invalid_configs_are_refused(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="invalid admission config"):
        AdmissionConfig(**bad)  # type: ignore[arg-type]
