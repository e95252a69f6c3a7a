"""The model's command-line tools: each started as the real console script in a subprocess
(to exit 0 and exit 2); the other cases call the same main() in-process."""
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from flexlink_model import LinkParameters, modes_cli
from flexlink_model.parameters import REQUIRED_IN_FILE
from flexlink_sim import simulate_cli

BIN = Path(sys.executable).parent
# Start-up imports numpy/scipy/numba (~1-2 s idle; over 60 s was seen at load 40 on 2 cores).
TIMEOUT = 300


def run(tool, *args):
    exe = BIN / tool
    assert exe.exists(), f"{exe} missing: run `make venv` (pip install -e .)"
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True,
                          timeout=TIMEOUT)


def test_modes_json_lists_flexible_modes_ascending():
    res = run("flexlink-modes", "--json")
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    clamped, free = data["hub_clamped_hz"], data["hub_free_hz"]
    assert clamped == sorted(clamped) and free == sorted(free)
    # Flexible modes only: the rigid-body mode (0 Hz) is left out; 4 elements give 8 bending
    # modes. Each family beside its analytic column: clamped-free, and the beam on a hub of the
    # link's inertia (test_model_modes solves that one independently); 4 cubic elements are
    # within 0.1 % on mode 1 (measured 0.0 % and 0.05 %).
    assert len(clamped) == len(free) == 8 and min(free) > 1.0
    assert math.isclose(clamped[0], data["analytic_clamped_free_hz"][0], rel_tol=1e-3)
    assert math.isclose(free[0], data["analytic_hub_inertia_hz"][0], rel_tol=1e-3)
    assert data["paper_hz"] == [23.0, 63.0, 124.0, 206.0]     # Table I: the paper's rod


def test_modes_elements_option_and_table(capsys):
    res = run("flexlink-modes", "--elements", 8, "--json")
    assert res.returncode == 0 and json.loads(res.stdout)["n_elements"] == 8
    assert modes_cli.main([]) == 0          # the table in-process: one script start suffices
    table = capsys.readouterr().out
    assert "clamped [Hz]" in table and "23.00" in table   # the paper column


def test_modes_of_another_link_have_no_paper_column_and_their_own_analytic_values(tmp_path):
    """A link that is not Table I's rod gets no paper column; with no hub inertia its free-hub
    analytic column is the pinned-free beam, f = (beta L)^2 / (2 pi L^2) sqrt(EJ / m)."""
    from flexlink_model.analytic import PINNED_FREE_BETA_L
    from flexlink_model.parameters import save_parameters
    other = LinkParameters(length=1.2, hub_inertia=0.0)
    path = tmp_path / "short.yaml"
    save_parameters(other, path)
    table = run("flexlink-modes", "--params", path)
    assert table.returncode == 0, table.stderr
    assert "paper" not in table.stdout.splitlines()[1] and "23.00" not in table.stdout
    assert "not the paper's Table I rod" in table.stdout
    data = json.loads(run("flexlink-modes", "--json", "--params", path).stdout)
    assert data["paper_hz"] is None
    expected = [b**2 / (2 * math.pi * 1.2**2) * math.sqrt(other.flexural_stiffness
                                                         / other.mass_per_length)
                for b in PINNED_FREE_BETA_L]
    assert data["analytic_hub_inertia_hz"][:3] == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("args, message", [
    (("--elements", 0), "--elements must be an integer >= 1, got 0"),
    (("--elements", "x"), "--elements must be an integer >= 1, got 'x'"),
])
def test_modes_bad_arguments_exit_2(args, message, capsys):
    """In-process, as for flexlink-simulate (a subprocess per case costs ~2 s of start-up);
    the next test runs the real script to its exit code 2."""
    with pytest.raises(SystemExit) as exit_info:
        modes_cli.main([str(a) for a in args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_modes_bad_parameter_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("length: -1\n")
    res = run("flexlink-modes", "--params", bad)
    assert res.returncode == 2
    assert "length = -1 m is out of range: allowed 0.0 < value <= 20.0" in res.stderr
    assert modes_cli.main(["--params", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read parameter file" in capsys.readouterr().err


def test_modes_reads_the_shipped_config(capsys):
    """In-process: the script's own start-up is proven by the tests above."""
    config = Path(__file__).resolve().parents[2] / "config" / "link_table1.yaml"
    assert modes_cli.main(["--json", "--params", str(config)]) == 0
    a = json.loads(capsys.readouterr().out)
    assert modes_cli.main(["--json"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert a == b


def test_simulate_writes_csv_json_and_plot(tmp_path):
    csv_path, png = tmp_path / "run.csv", tmp_path / "run.png"
    res = run("flexlink-simulate", "--q0-deg", 15, "--duration", 0.5, "--torque-pulse", 2.0, 0.1,
              "--out", csv_path, "--plot", png)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == summary["samples"] == 501
    assert list(rows[0]) == ["t", "q", "q_measured", "strain", "strain_measured", "torque"]
    assert math.isclose(float(rows[0]["q"]), math.radians(15.0))
    hold = float(rows[0]["torque"])
    # The pulse is applied for exactly 100 periods on top of the holding torque.
    torques = [float(r["torque"]) for r in rows[1:]]
    assert sum(math.isclose(t, hold + 2.0) for t in torques) == 100
    assert math.isclose(torques[-1], hold)
    # +2 N m for 0.1 s pushes the link up from 15 deg.
    assert summary["q_max_deg"] > 16.0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    json_path = tmp_path / "run.json"
    res = run("flexlink-simulate", "--duration", 0.05, "--release", "--q0-deg", 10, "--out", json_path)
    assert res.returncode == 0, res.stderr
    data = json.loads(json_path.read_text())
    assert len(data["t"]) == 51 and data["meta"]["release"] is True
    # Released at 10 deg with no torque: it starts to fall back towards 0.
    assert data["q"][-1] < data["q"][0] and data["torque"][-1] == 0.0


@pytest.mark.parametrize("args, message", [
    (("--duration", -1), "--duration must be in (0, 3600], got '-1'"),
    (("--duration", "nan"), "--duration must be in (0, 3600]"),
    (("--q0-deg", 120), "--q0-deg must be in [-90, 90], got '120'"),
    (("--torque-pulse", "a", 0.1), "--torque-pulse AMPLITUDE must be a number, got 'a'"),
    (("--torque-pulse", 1.0, -2), "--torque-pulse DURATION must be in (0, 3600], got '-2'"),
    (("--out", "run.txt"), "--out must end in .csv or .json, got 'run.txt'"),
    (("--plot", "/nonexistent-dir/p.png"), "--plot: directory '/nonexistent-dir' does not exist"),
    (("--elements", 0), "--elements must be an integer in 1..64, got 0"),
    (("--dt", 0.01, "--duration", 0.001), "must be at least one period"),
])
def test_simulate_bad_arguments_exit_2(args, message, capsys):
    """In-process (main() is what the console script calls; a subprocess per case would cost
    ~2 s of start-up each); the next test runs the real script for one of them."""
    with pytest.raises(SystemExit) as exit_info:
        simulate_cli.main([str(a) for a in args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_simulate_console_script_rejects_bad_duration():
    res = run("flexlink-simulate", "--duration", 0)
    assert res.returncode == 2 and "--duration must be in (0, 3600], got '0'" in res.stderr


def test_simulate_bad_parameter_file_and_divergence(tmp_path, capsys):
    """In-process: main()'s return value is the script's exit code (its start-up is run for
    real above)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("mounting: sideways\n")
    assert simulate_cli.main(["--params", str(bad)]) == 2
    assert ("mounting = 'sideways' is not allowed: one of 'below', 'above', 'horizontal'"
            in capsys.readouterr().err)
    absurd = tmp_path / "absurd.yaml"
    table_one = "".join(f"{k}: {getattr(LinkParameters(), k)!r}\n" for k in REQUIRED_IN_FILE)
    absurd.write_text(table_one + "torque_limit: 1.0e6\n")
    assert simulate_cli.main(["--params", str(absurd), "--torque-pulse", "1e6", "2",
                              "--duration", "2"]) == 1
    assert "the simulation diverged" in capsys.readouterr().err
