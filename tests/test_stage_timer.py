"""Stage timings (rlcore/stage_timer.py): exclusive of nested stages, absorbed by an evaluation,
turned into milliseconds per env step and a run's breakdown weighted by env steps."""

from __future__ import annotations

import pytest

from rlcore.stage_timer import StageTimer, format_breakdown, ms_per_step, run_breakdown


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_nested_stage_is_not_counted_in_the_stage_around_it():
    clock = FakeClock()
    timer = StageTimer(clock)
    with timer.stage("env_step"):
        clock.now += 1.0
        with timer.stage("encode"):
            clock.now += 2.0
        clock.now += 0.5
    timer.move("env_step", "render", 0.25)  # measured elsewhere (by the env), inside env_step
    with timer.stage("encode"):
        clock.now += 1.0
    assert timer.take() == {"env_step": pytest.approx(1.25), "encode": 3.0, "render": 0.25}
    assert timer.take() == {}  # take starts again from zero


def test_an_absorbing_stage_keeps_what_runs_inside_it():
    clock = FakeClock()
    timer = StageTimer(clock)
    with timer.stage("evaluation", absorb=True):
        with timer.stage("env_step"):
            clock.now += 3.0
        timer.move("env_step", "render", 1.0)
    with timer.stage("env_step"):  # absorbing ends with its stage
        clock.now += 1.0
    assert timer.take() == {"evaluation": 3.0, "env_step": 1.0}


def test_stage_seconds_become_milliseconds_per_env_step_with_the_rest_as_other():
    row = ms_per_step({"env_step": 0.4, "policy_update": 1.0}, wall_s=2.0, env_steps=100)
    assert row == {"time/env_step_ms": pytest.approx(4.0), "time/policy_update_ms": pytest.approx(10.0),
                   "time/other_ms": pytest.approx(6.0), "time/total_ms": pytest.approx(20.0)}


def test_a_runs_breakdown_weighs_its_epochs_by_env_steps_and_skips_untimed_rows():
    rows = [{"epoch": 1, "env_steps": 100},  # a row from before the timings (a resumed old run)
            {"epoch": 2, "env_steps": 200, "time/env_step_ms": 4.0, "time/total_ms": 10.0},
            {"epoch": 3, "env_steps": 500, "time/env_step_ms": 2.0, "time/total_ms": 20.0}]
    breakdown = run_breakdown(rows)
    assert breakdown == {"env_step": pytest.approx((4 * 100 + 2 * 300) / 400),
                         "total": pytest.approx((10 * 100 + 20 * 300) / 400)}
    assert format_breakdown(breakdown) == "17.5 ms per env step: env_step 2.5"
    assert run_breakdown(rows[:1]) == {}
