"""The suite's critical path under ``--dist loadgroup``, from a run's per-test wall times.

Usage: ``.venv/bin/python test/support/schedule_report.py LOG [--realtime NODEIDS] [--workers 2 3]
[--write-group-seconds FILE]``. ``LOG`` is the file ``FLEXLINK_TEST_CPU_LOG`` names (one JSON line
per test, wall seconds with set-up and teardown); each test's xdist group is the one its line
names (``group``), else its file, or ``realtime`` for the node ids listed in ``NODEIDS`` (one a
line: ``pytest --collect-only -q -m realtime``, for a log without groups).

It prints each group's wall time, the longest first; the bound no schedule of ``m`` workers can
beat (the longest group, or the total over ``m``); the longest-first (LPT) schedule; and
pytest-xdist's own schedule replayed for the collection order of the log and for the
longest-first order (test/conftest.py's): xdist hands a worker its next whole group once it
has 2 tests or fewer left (``LoadScopeScheduling._reschedule``), and by default sorts the
groups by their number of tests, not their time (``--loadscope-reorder``). The replay assumes
each test takes the wall time it took in the log, whatever runs beside it.

``--write-group-seconds`` writes {group: wall seconds} (JSON, rounded) for test/conftest.py's
longest-first order.
"""
from __future__ import annotations

import argparse
import heapq
import json
from collections import OrderedDict


def read_tests(lines, realtime=frozenset()) -> list[tuple[str, str, float]]:
    """(node id, group, wall s) per test, in the log's order (a failure's extra line skipped)."""
    out = []
    for line in lines:
        row = json.loads(line) if line.strip() else {}
        if "wall_s" not in row:
            continue
        test = row["test"]
        group = row.get("group") or ("realtime" if test in realtime else test.split("::", 1)[0])
        out.append((test, group, float(row["wall_s"])))
    return out


def group_seconds(tests) -> "OrderedDict[str, list]":
    """group -> [wall s, tests], in the order each group first appears."""
    groups: OrderedDict[str, list] = OrderedDict()
    for _, group, wall in tests:
        entry = groups.setdefault(group, [0.0, 0])
        entry[0] += wall
        entry[1] += 1
    return groups


def lpt_makespan(durations, workers: int) -> float:
    """Longest processing time first: each group, the longest first, to the least loaded worker."""
    loads = [0.0] * workers
    for d in sorted(durations, reverse=True):
        heapq.heapreplace(loads, loads[0] + d)
    return max(loads)


def xdist_makespan(units, workers: int) -> tuple[float, list[list[str]]]:
    """pytest-xdist's loadgroup schedule replayed: ``units`` is [(group, [test wall s...])] in
    the order xdist sends them. Each worker first gets one unit, then one more while it has 2
    tests or fewer pending, also after each test it completes. Returns the makespan and each
    worker's groups in the order they ran."""
    queue = list(units)
    pending = [[] for _ in range(workers)]          # per worker: [(group, wall)] not yet done
    ran = [[] for _ in range(workers)]

    def assign(w):
        group, walls = queue.pop(0)
        pending[w].extend((group, x) for x in walls)
        ran[w].append(group)

    for w in range(workers):
        if queue:
            assign(w)
    for w in range(workers):
        if queue and len(pending[w]) <= 2:
            assign(w)
    clock = [0.0] * workers
    events = [(pending[w][0][1], w) for w in range(workers) if pending[w]]
    heapq.heapify(events)
    end = 0.0
    while events:
        t, w = heapq.heappop(events)
        pending[w].pop(0)
        clock[w] = end = max(end, t)
        if queue and len(pending[w]) <= 2:
            assign(w)
        if pending[w]:
            heapq.heappush(events, (t + pending[w][0][1], w))
    return end, ran


def units_in_order(tests, order) -> list[tuple[str, list[float]]]:
    walls: OrderedDict[str, list[float]] = OrderedDict((g, []) for g in order)
    for _, group, wall in tests:
        walls[group].append(wall)
    return list(walls.items())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log")
    parser.add_argument("--realtime", help="file of the realtime-marked node ids, one a line")
    parser.add_argument("--workers", type=int, nargs="+", default=[2, 3])
    parser.add_argument("--top", type=int, default=15, help="groups listed (0: all)")
    parser.add_argument("--write-group-seconds", metavar="FILE")
    args = parser.parse_args(argv)
    realtime = set()
    if args.realtime:
        with open(args.realtime) as f:
            realtime = {line.strip() for line in f if "::" in line}
    with open(args.log) as f:
        tests = read_tests(f, frozenset(realtime))
    groups = group_seconds(tests)
    total = sum(wall for wall, _ in groups.values())
    longest = sorted(groups, key=lambda g: -groups[g][0])
    shown = longest[:args.top] if args.top else longest
    print(f"{'wall s':>8} {'tests':>5}  group")
    for g in shown:
        print(f"{groups[g][0]:8.1f} {groups[g][1]:5d}  {g}")
    print(f"{total:8.1f} {len(tests):5d}  all {len(groups)} groups")
    by_count = sorted(groups, key=lambda g: -groups[g][1])          # stable: xdist's reorder
    for m in args.workers:
        bound = max(groups[longest[0]][0], total / m)
        xdist_default, _ = xdist_makespan(units_in_order(tests, by_count), m)
        xdist_longest, ran = xdist_makespan(units_in_order(tests, longest), m)
        lpt = lpt_makespan([wall for wall, _ in groups.values()], m)
        print(f"\n{m} workers: bound {bound:.0f} s (longest group {groups[longest[0]][0]:.0f} s, "
              f"total / {m} = {total / m:.0f} s); LPT {lpt:.0f} s")
        print(f"  xdist, groups by number of tests (default reorder): {xdist_default:.0f} s")
        print(f"  xdist, groups longest first (--no-loadscope-reorder + conftest order): "
              f"{xdist_longest:.0f} s")
        for w, names in enumerate(ran):
            print(f"    worker {w}: {sum(groups[g][0] for g in names):.0f} s, first {names[:3]}")
    if args.write_group_seconds:
        with open(args.write_group_seconds, "w") as f:
            json.dump({g: round(groups[g][0], 1) for g in longest}, f, indent=1)
            f.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
