"""The simulated actuators' timeline: queued moves follow one another without a pause, whenever the
controller's loop gets to look; a target that comes after the robot stopped starts when it comes.
On a clock the test sets (no wall clock involved)."""

from __future__ import annotations

import numpy as np
import pytest

import vcpp.sim.actuators as actuators
from vcpp.robot.kinematics import robot_by_name


class Clock:
    def __init__(self):
        self.now = 100.0

    def monotonic(self):
        return self.now


class Robot(actuators.Actuators):
    """The actuators alone: what the controller's protocol side would send is recorded, not sent."""

    def __init__(self, clock):
        self.robot = robot_by_name("r17")
        self.time_scale = 1.0
        self.q = self.robot.config(np.array(60.0), np.array(10.0), np.array(0.0)).reshape(3)
        self.queue, self.motion, self.suction_at, self.suction = [], None, {}, False
        self.progress, self.plan_id, self.events = {}, "p", []
        self.clock = clock

    def log(self, **event):
        self.events.append((self.clock.now, event))

    def send(self, conn, message):
        pass

    def stream(self, conn):
        pass

    def _save_state(self):
        pass

    def reached(self):
        return [(t, e["index"]) for t, e in self.events if e.get("event") == "reached"]


@pytest.fixture
def clock(monkeypatch):
    c = Clock()
    monkeypatch.setattr(actuators.time, "monotonic", c.monotonic)
    return c


def test_queued_moves_follow_without_the_loops_lateness(clock):
    bot = Robot(clock)
    r = bot.robot
    l1, l2 = 60.0, 10.0
    targets = [r.config(np.array(l1 + 2.5 * k), np.array(l2), np.array(0.0)).reshape(3) for k in (1, 2, 3)]  # 1 s each
    for i, q in enumerate(targets):
        bot.queue.append((i, q, clock.now))
    bot.advance(None)
    # the loop looks again only 2.7 s later (a slow machine): two moves are done, the third 0.7 s in
    clock.now += 2.7
    bot.advance(None)
    assert [i for _, i in bot.reached()] == [0, 1]
    assert bot.motion is not None and bot.motion[3] == pytest.approx(102.0)  # the third began at 2 s, not 2.7
    l1_now = float(r.lengths(bot.q)[0])
    assert l1_now == pytest.approx(l1 + 2.5 * 2.7, abs=1e-9)  # where the robot is at 2.7 s
    clock.now += 0.3
    bot.advance(None)
    assert [i for _, i in bot.reached()] == [0, 1, 2] and bot.motion is None


def test_a_target_that_comes_after_the_robot_stopped_starts_when_it_comes(clock):
    bot = Robot(clock)
    r = bot.robot
    first = r.config(np.array(62.5), np.array(10.0), np.array(0.0)).reshape(3)  # 1 s
    bot.queue.append((0, first, clock.now))
    bot.advance(None)
    clock.now += 1.5  # the first move ended at 1 s; the next target comes at 1.5 s
    second = r.config(np.array(65.0), np.array(10.0), np.array(0.0)).reshape(3)
    bot.queue.append((1, second, clock.now))
    bot.advance(None)
    assert [i for _, i in bot.reached()] == [0]
    assert bot.motion[3] == pytest.approx(101.5)  # not at 1 s: it was not there yet
