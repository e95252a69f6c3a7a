"""``docs/python-api.md`` runs as written (doctest), against a lock-step bag the bring-up records.

The page's ten-line example reads back a lock-step bag of Test 1 and checks it equals the
offline run sample for sample. Recording the full 10 s through the nodes costs about a minute
under load; the bag here is Test 1's schedule cut to 1.5 s (the same steps: +15 deg, -10 deg at
0.5 s), whose samples are the first ones of Test 1, so the page's prefix comparison holds for it
exactly as for the full run.
"""
from __future__ import annotations

import doctest
import re
import textwrap
from pathlib import Path

import pytest

from support.ros_process import NodeProcess

pytestmark = pytest.mark.ros

PAGE = Path(__file__).resolve().parents[2] / "docs" / "python-api.md"
RUN_TIMEOUT_S = 240.0     # bounds a hang: 1500 lock-step round trips and the start-up


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("python_api")
    scenario = folder / "test1_short.yaml"
    scenario.write_text(textwrap.dedent("""\
        duration_s: 1.5
        controller_settings: {mpc: mpc_test1}
        steps:
          - {t: 0.0, q_ref_deg: 15.0}
          - {t: 0.5, q_ref_deg: -10.0}
        """))
    with NodeProcess(["flexlink-bringup", "--plant", "sim", "--controller", "mpc",
                      "--estimator", "kalman", "--scenario", str(scenario), "--lockstep",
                      "--record", str(folder / "runs"), "--no-report",
                      "--timeout", str(RUN_TIMEOUT_S)]) as run:
        assert run.wait(RUN_TIMEOUT_S + 30) == 0, run.output[-4000:]
    match = re.search(r"\[bringup\] bag: (\S+)", run.output)
    assert match, run.output[-4000:]
    return Path(match.group(1))


def test_the_python_api_page_runs_as_written(lockstep_bag, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)           # the page writes out/test1.png
    result = doctest.testfile(str(PAGE), module_relative=False, globs={"BAG": lockstep_bag},
                              optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE,
                              verbose=False, report=True)
    assert result.attempted > 10, result
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed (above)"
    assert (tmp_path / "out" / "test1.png").stat().st_size > 10_000
