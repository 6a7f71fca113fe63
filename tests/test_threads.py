"""A Robot shared by threads gives the serial results, bit for bit (issue #14: "Robot is not thread-safe")."""

from __future__ import annotations

import pickle
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from conftest import random_states
from symbolic.evaluation import default_backend, interpreted
from symbolic.pgk6 import Robot

THREADS = 8


def _in_threads(work, count=THREADS):
    """``work(t)`` for t in range(count), all started at once (a barrier), in ``count`` threads."""
    barrier = threading.Barrier(count)

    def run(t):
        barrier.wait()
        return work(t)

    with ThreadPoolExecutor(count) as pool:
        return list(pool.map(run, range(count)))


def test_per_sample_calls_from_8_threads_equal_serial(robot):
    """Each thread evaluates every sample (so that threads overlap on the same evaluators) in its own order."""
    n = 1500
    pose, vel, acc = random_states(robot, n, seed=11)
    Qm = robot.inverse_dynamics(pose, vel, acc)

    def one(k):
        return (robot.inverse_dynamics(pose[k], vel[k], acc[k]), robot.forward_dynamics(pose[k], vel[k], Qm[k]),
                robot.ik(pose[k]), robot.jacobian(pose[k]))

    serial = [one(k) for k in range(n)]

    def work(t):
        order = np.random.default_rng(t).permutation(n)
        return order, [one(k) for k in order]

    for order, results in _in_threads(work):
        for k, got in zip(order, results):
            for a, b in zip(got, serial[k]):
                np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("split", ["equal", "unequal"])
def test_thread_pool_on_chunks_equals_the_serial_batch(robot, split):
    """Chunks of one batch evaluated by 8 threads at once: every row is the serial batch's, bit for bit. The
    unequal split mixes chunks below and above the lane-kernel block, so both C entry points run side by side."""
    n = 20000
    pose, vel, acc = random_states(robot, n, seed=12)
    serial = robot.inverse_dynamics(pose, vel, acc)
    serial_fd = robot.forward_dynamics(pose, vel, serial)
    if split == "equal":
        edges = np.linspace(0, n, 4 * THREADS + 1).astype(int)
    else:
        sizes = np.random.default_rng(5).choice([1, 2, 3, 7, 8, 9, 15, 64, 333, 1000, 2500], size=60)
        edges = np.unique(np.concatenate([[0], np.minimum(np.cumsum(sizes), n), [n]]))
    chunks = list(zip(edges[:-1], edges[1:]))

    def work(t):
        return [(a, b, robot.inverse_dynamics(pose[a:b], vel[a:b], acc[a:b]),
                 robot.forward_dynamics(pose[a:b], vel[a:b], serial[a:b])) for a, b in chunks[t::THREADS]]

    seen = 0
    for results in _in_threads(work):
        for a, b, Qm, acc_back in results:
            Qm, acc_back = np.atleast_2d(Qm), np.atleast_2d(acc_back)   # a chunk of one row is one sample
            np.testing.assert_array_equal(Qm, serial[a:b])
            np.testing.assert_array_equal(acc_back, serial_fd[a:b])
            seen += b - a
    assert seen == n


def test_first_use_from_8_threads_builds_the_evaluators_once(robot):
    calls = []

    def counting(functions, label):
        calls.append(label)
        return default_backend()(functions, label)

    fresh = Robot(robot.params, evaluator=counting)
    pose, vel, acc = random_states(robot, 8, seed=13)
    results = _in_threads(lambda t: fresh.inverse_dynamics(pose[t], vel[t], acc[t]))
    assert len(calls) == 1
    np.testing.assert_array_equal(np.array(results), robot.inverse_dynamics(pose, vel, acc))


def test_interpreted_backend_shared_by_threads_equals_serial(robot):
    """The evaluator interface holds for CasADi's interpreter too (its work memory is per call)."""
    slow = Robot(robot.params, evaluator=interpreted)
    pose, vel, acc = random_states(robot, 24, seed=14)
    serial = slow.inverse_dynamics(pose, vel, acc)
    results = _in_threads(lambda t: (slow.inverse_dynamics(pose[t::THREADS], vel[t::THREADS], acc[t::THREADS]),
                                     [slow.inverse_dynamics(pose[k], vel[k], acc[k]) for k in range(t, 24, THREADS)]))
    for t, (batch, singles) in enumerate(results):
        np.testing.assert_array_equal(batch, serial[t::THREADS])
        np.testing.assert_array_equal(np.array(singles), serial[t::THREADS])


def test_a_pickled_robot_rebuilds_its_evaluators(robot):
    pose, vel, acc = random_states(robot, 3, seed=15)
    expected = robot.inverse_dynamics(pose, vel, acc)            # evaluators loaded: ctypes, which does not pickle
    copy = pickle.loads(pickle.dumps(robot))
    assert copy.params.fingerprint() == robot.params.fingerprint() and copy._evaluators is None
    np.testing.assert_array_equal(copy.inverse_dynamics(pose, vel, acc), expected)
