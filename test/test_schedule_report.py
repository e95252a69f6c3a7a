"""test/support/schedule_report.py: the schedules it replays, worked out by hand."""
import json

from support.schedule_report import group_seconds, lpt_makespan, read_tests, xdist_makespan


def test_lpt_gives_each_group_the_least_loaded_worker_longest_first():
    # 5 | 4, then 3 -> 4 (7), 3 -> 5 (8), 3 -> 7 (10): 10 s, one more than the best split (9 s:
    # 5 + 4 | 3 + 3 + 3), the known price of the greedy rule.
    assert lpt_makespan([3, 5, 3, 4, 3], 2) == 10
    assert lpt_makespan([3, 5, 3, 4, 3], 5) == 5


def test_xdist_hands_the_next_group_to_a_worker_with_two_tests_or_fewer_left():
    """pytest-xdist (LoadScopeScheduling._reschedule) gives a worker its next whole group once
    it has 2 tests or fewer pending, even while the one it runs is long: sent in the order
    X (one 10 s test), Y (1 s), W (10 s), Z (1 s), worker 0 takes X and at once W, worker 1
    Y and Z, so the run takes 20 s where the longest-first order takes 11 s."""
    units = [("X", [10.0]), ("Y", [1.0]), ("W", [10.0]), ("Z", [1.0])]
    end, ran = xdist_makespan(units, 2)
    assert end == 20.0 and ran == [["X", "W"], ["Y", "Z"]]
    end, ran = xdist_makespan(sorted(units, key=lambda u: -sum(u[1])), 2)
    assert end == 11.0 and ran == [["X", "Y"], ["W", "Z"]]
    # a worker with 3 tests pending takes no second group: C goes to the one running B (5 s),
    # though worker 0 is free after 3 s
    end, ran = xdist_makespan([("A", [1.0, 1.0, 1.0]), ("B", [5.0]), ("C", [1.0])], 2)
    assert ran == [["A"], ["B", "C"]] and end == 6.0


def test_the_log_lines_are_grouped_by_their_group_or_file():
    lines = [json.dumps({"test": "test/a.py::t1", "group": "realtime", "wall_s": 2.0, "cpu_s": 1}),
             json.dumps({"test": "test/b.py::t1", "wall_s": 1.5, "cpu_s": 1}),
             json.dumps({"test": "test/b.py::t1", "when": "call", "failure": "..."}),
             json.dumps({"test": "test/b.py::t2", "wall_s": 0.5, "cpu_s": 1})]
    groups = group_seconds(read_tests(lines))
    assert dict(groups) == {"realtime": [2.0, 1], "test/b.py": [2.0, 2]}
    assert read_tests(lines[1:2], realtime=frozenset({"test/b.py::t1"}))[0][1] == "realtime"
